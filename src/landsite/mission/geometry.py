"""Footprint and transit geometry of the descent (pure functions over the grid and the obstacle map).

Image footprints and their cores at an altitude, the site size, the clearance of viewpoints above
the prior DSM, lines of sight, short open paths between capture points, and transits that climb,
cruise above the tallest obstacle on the way plus a margin, and descend vertically.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy import ndimage

from landsite.errors import InputError
from landsite.grid import Grid
from landsite.sensing.camera import Intrinsics

#: Yaw (rad) of every capture: body x north, so image right is east and image up is north.
CAPTURE_YAW = math.pi / 2.0


def footprint_size(altitude: float, intrinsics: Intrinsics) -> tuple[float, float]:
    """Ground footprint (east-west, north-south) in m of a nadir capture at ``altitude`` m.

    With :data:`CAPTURE_YAW` the image width runs east: 2 h tan(HFOV / 2) x 2 h tan(VFOV / 2).

    >>> k = Intrinsics.from_hfov(640, 480, math.radians(90.0))
    >>> [round(v, 6) for v in footprint_size(40.0, k)]
    [80.0, 60.0]
    """
    if not (math.isfinite(altitude) and altitude > 0):
        raise InputError(f"altitude must be a finite number > 0 m, got {altitude!r}")
    return altitude * intrinsics.width / intrinsics.fx, altitude * intrinsics.height / intrinsics.fy


def core_half_cells(altitude: float, intrinsics: Intrinsics, cell_size: float, overlap: float
                    ) -> tuple[int, int]:
    """Half-size (rows, cols) in cells of the core a capture is planned to cover.

    The core is the footprint shrunk by ``overlap`` (a fraction of the footprint), so neighbouring
    footprints overlap by at least that much; the core is (2 nr + 1) x (2 nc + 1) whole cells around
    the cell under the camera.

    >>> core_half_cells(40.0, Intrinsics.from_hfov(640, 480, math.radians(90.0)), 2.0, 0.2)
    (11, 15)
    """
    if not 0.0 <= overlap < 1.0:
        raise InputError(f"footprint overlap must be in [0, 1), got {overlap!r}")
    fw, fh = footprint_size(altitude, intrinsics)
    nc = math.floor(fw * (1.0 - overlap) / (2.0 * cell_size) - 0.5 + 1e-9)
    nr = math.floor(fh * (1.0 - overlap) / (2.0 * cell_size) - 0.5 + 1e-9)
    return max(nr, 0), max(nc, 0)


def site_cells(drone_radius: float, margin: float, cell_size: float) -> int:
    """Edge k (cells) of a site: the drone's footprint plus the clearance margin on every side.

    >>> site_cells(0.5, 2.2, 2.0)
    3
    """
    for name, v in (("drone_radius", drone_radius), ("margin", margin), ("cell_size", cell_size)):
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"{name} must be a finite number >= 0 m, got {v!r}")
    if cell_size <= 0:
        raise InputError(f"cell_size must be > 0 m, got {cell_size!r}")
    return max(1, math.ceil((2.0 * drone_radius + 2.0 * margin) / cell_size - 1e-9))


def disc(radius_m: float, cell_size: float) -> np.ndarray:
    """Cells whose square meets a disc of ``radius_m`` around the centre cell's centre."""
    n = math.ceil(radius_m / cell_size + 0.5)
    o = np.arange(-n, n + 1) * cell_size
    # distance from the centre point to the nearest point of each cell square
    d = np.maximum(np.abs(o) - cell_size / 2.0, 0.0)
    return np.hypot(d[:, None], d[None, :]) <= radius_m + 1e-9


def clearance_height(obstacle_height: np.ndarray, radius_m: float, cell_size: float) -> np.ndarray:
    """(rows, cols) tallest prior obstacle (m) within ``radius_m`` of each cell centre (outside: 0)."""
    return ndimage.maximum_filter(np.asarray(obstacle_height, dtype=np.float64),
                                  footprint=disc(radius_m, cell_size), mode="constant", cval=0.0)


def clearance_reach(radius_m: float, cell_size: float) -> int:
    """How many cells away an obstacle still counts in :func:`clearance_height` (its disc's half-size)."""
    return disc(radius_m, cell_size).shape[0] // 2


def safe_viewpoints(obstacle_height: np.ndarray, altitude: float, radius_m: float, margin: float,
                    cell_size: float) -> np.ndarray:
    """(rows, cols) bool: cell centres above which the drone can hover at ``altitude`` m.

    Safe where every prior obstacle within ``radius_m`` is at least ``margin`` m below the drone.
    """
    return clear_above(clearance_height(obstacle_height, radius_m, cell_size), altitude, margin)


def clear_above(clearance: np.ndarray, altitude: float, margin: float) -> np.ndarray:
    """(rows, cols) bool: :func:`safe_viewpoints` from the cells' :func:`clearance_height` (m)."""
    return clearance <= altitude - margin


def refresh_box(out: np.ndarray, source: np.ndarray, fn, reach: int, box: tuple[int, int, int, int]) -> None:
    """Bring ``out`` = ``fn(source)`` up to date, in place, after ``source`` changed inside ``box``.

    ``fn`` maps a (rows, cols) array to one of its shape, each cell's value depending only on the
    cells of ``source`` within ``reach`` cells of it (rows and columns) and on the area's edge as
    such (:func:`clearance_height`, :func:`occluders`). The cells within ``reach`` of ``box``
    (i0, i1, j0, j1: rows i0:i1, columns j0:j1) are recomputed from the window ``reach`` wider
    again, clipped at the area's edge, so that every value is the one ``fn`` gives the whole area.
    """
    rows, cols = source.shape
    i0, i1, j0, j1 = box
    a0, a1, b0, b1 = max(i0 - reach, 0), min(i1 + reach, rows), max(j0 - reach, 0), min(j1 + reach, cols)
    w0, w1, v0, v1 = max(a0 - reach, 0), min(a1 + reach, rows), max(b0 - reach, 0), min(b1 + reach, cols)
    out[a0:a1, b0:b1] = fn(source[w0:w1, v0:v1])[a0 - w0:a1 - w0, b0 - v0:b1 - v0]


def line_of_sight(p, i: np.ndarray, j: np.ndarray, obstacle_height: np.ndarray, grid: Grid) -> np.ndarray:
    """Whether the centre of each cell (i, j), at its own prior surface height, is seen from ``p``.

    The ray from ``p`` ((3,) m, or (n, 3): one viewpoint per cell) is sampled every half cell; it is
    blocked where the prior DSM of another cell rises above it. Returns (n,) bool.

    >>> h = np.zeros((1, 10)); h[0, 5] = 50.0  # a tower at x = 10..12 m
    >>> g = Grid(0, 0, 2, 1, 10)
    >>> line_of_sight((1.0, 1.0, 20.0), np.zeros(3, int), np.array([2, 7, 9]), h, g).tolist()
    [True, False, False]
    """
    i = np.asarray(i, dtype=np.int64).ravel()
    j = np.asarray(j, dtype=np.int64).ravel()
    if i.size == 0:
        return np.zeros(0, dtype=bool)
    h = np.ascontiguousarray(obstacle_height, dtype=np.float64)
    p = np.ascontiguousarray(np.broadcast_to(np.asarray(p, dtype=np.float64), (i.size, 3)))
    out = np.empty(i.size, dtype=np.bool_)
    _los_kernel(p, i, j, h, float(grid.x0), float(grid.y0), float(grid.cell_size), out)
    return out


def line_of_sight_reference(p, i, j, obstacle_height: np.ndarray, grid: Grid) -> np.ndarray:
    """:func:`line_of_sight` in plain NumPy (all samples of every ray at once): the test reference."""
    i = np.asarray(i, dtype=np.int64).ravel()
    j = np.asarray(j, dtype=np.int64).ravel()
    if i.size == 0:
        return np.zeros(0, dtype=bool)
    h = np.asarray(obstacle_height, dtype=np.float64)
    p = np.broadcast_to(np.asarray(p, dtype=np.float64), (i.size, 3))
    px, py, pz = p[:, 0:1], p[:, 1:2], p[:, 2:3]
    s = grid.cell_size
    (tx, ty), tz = grid.cell_centre(i, j), h[i, j]
    dist = np.hypot(tx - px[:, 0], ty - py[:, 0])
    n = max(2, math.ceil(float(dist.max()) / (0.5 * s)))
    t = np.arange(1, n)[None, :] / n
    sx = px + (tx[:, None] - px) * t
    sy = py + (ty[:, None] - py) * t
    sz = pz + (tz[:, None] - pz) * t
    sj = np.floor((sx - grid.x0) / s).astype(np.int64)
    si = np.floor((sy - grid.y0) / s).astype(np.int64)
    inside = (si >= 0) & (si < grid.rows) & (sj >= 0) & (sj < grid.cols)
    under = np.where(inside, h[np.clip(si, 0, grid.rows - 1), np.clip(sj, 0, grid.cols - 1)], 0.0)
    own = (si == i[:, None]) & (sj == j[:, None])
    return ~np.any((under > sz + 1e-6) & ~own, axis=1)


@numba.njit(cache=True, nogil=True)
def _los_kernel(p, ti, tj, h, x0, y0, s, out):  # pragma: no cover - compiled
    """Per ray: march from the viewpoint to the target cell centre every half cell, stop when blocked.

    The samples are those of :func:`line_of_sight_reference` (n = ceil(max distance / (s / 2)) per
    batch there; per ray here, which only adds samples, so a ray seen here is seen there too unless
    a sample falls exactly on an edge).
    """
    rows, cols = h.shape
    for k in range(ti.size):
        i, j = ti[k], tj[k]
        tx = x0 + (j + 0.5) * s
        ty = y0 + (i + 0.5) * s
        tz = h[i, j]
        dx, dy, dz = tx - p[k, 0], ty - p[k, 1], tz - p[k, 2]
        n = max(2, math.ceil(math.sqrt(dx * dx + dy * dy) / (0.5 * s)))
        seen = True
        for m in range(1, n):
            t = m / n
            si = math.floor((p[k, 1] + dy * t - y0) / s)
            sj = math.floor((p[k, 0] + dx * t - x0) / s)
            if si < 0 or si >= rows or sj < 0 or sj >= cols or (si == i and sj == j):
                continue
            if h[si, sj] > p[k, 2] + dz * t + 1e-6:
                seen = False
                break
        out[k] = seen


#: Width (cells) of what :func:`occluders` keeps: narrower obstacles hide little.
OCCLUDER_WIDTH = 2


def occluders(obstacle_height: np.ndarray, width_cells: int = OCCLUDER_WIDTH) -> np.ndarray:
    """Heights (m) that hide the ground from the camera: the prior DSM without thin spikes.

    A grey opening over ``width_cells`` x ``width_cells`` cells keeps buildings and tree crowns and
    drops what is narrower (a lamp post or phone booth tops its cell's DSM but hides little); a
    cell's value depends on the heights within ``width_cells`` of it (:func:`refresh_box`).
    """
    h = np.asarray(obstacle_height, dtype=np.float64)
    return ndimage.grey_opening(h, size=(width_cells, width_cells), mode="nearest") if width_cells > 1 else h


def order_path(points: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Order of ``points`` (n, 2) m for a short open path from ``start`` (2,): nearest neighbour + 2-opt.

    >>> order_path(np.array([[3.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), np.zeros(2)).tolist()
    [1, 2, 0]
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = len(pts)
    if n <= 1:
        return np.arange(n)
    left = np.ones(n, dtype=bool)
    order = np.empty(n, dtype=np.int64)
    cur = np.asarray(start, dtype=np.float64)
    for m in range(n):
        d = np.hypot(*(pts - cur).T)
        d[~left] = np.inf
        nxt = int(np.argmin(d))
        order[m], left[nxt], cur = nxt, False, pts[nxt]
    # 2-opt on the open path start -> p[order[0]] -> ... (the start is fixed, the end is free)
    route = np.vstack([np.asarray(start, dtype=np.float64)[None], pts[order]])
    idx = np.concatenate([[-1], order])
    for _ in range(100):
        improved = False
        for i in range(0, n - 1):
            a, b = route[i], route[i + 1]
            c, d = route[i + 2:], np.vstack([route[i + 3:], np.full((1, 2), np.nan)])
            old = np.hypot(*(a - b)) + np.where(np.isnan(d[:, 0]), 0.0, np.hypot(*(c - d).T))
            new = np.hypot(*(a - c).T) + np.where(np.isnan(d[:, 0]), 0.0, np.hypot(*(b - d).T))
            gain = old - new
            j = int(np.argmax(gain))
            if gain[j] > 1e-9:
                j += i + 2  # reverse route[i + 1 .. j]
                route[i + 1:j + 1] = route[i + 1:j + 1][::-1]
                idx[i + 1:j + 1] = idx[i + 1:j + 1][::-1]
                improved = True
        if not improved:
            break
    return idx[1:]


def path_length(points: np.ndarray, start: np.ndarray) -> float:
    """Horizontal length (m) of the open path start -> points[0] -> ... -> points[-1]."""
    route = np.vstack([np.asarray(start, dtype=np.float64).reshape(1, 2),
                       np.asarray(points, dtype=np.float64).reshape(-1, 2)])
    return float(np.hypot(*np.diff(route, axis=0).T).sum())


def corridor_height(a: np.ndarray, b: np.ndarray, obstacle_height: np.ndarray, grid: Grid,
                    radius_m: float) -> float:
    """Tallest prior obstacle (m) within ``radius_m`` of the horizontal segment a -> b (m, (2,) or (3,))."""
    a = np.asarray(a, dtype=np.float64)[:2]
    b = np.asarray(b, dtype=np.float64)[:2]
    s = grid.cell_size
    reach = radius_m + s * math.sqrt(0.5)  # a cell counts if any part of it is within the radius
    lo = np.minimum(a, b) - reach
    hi = np.maximum(a, b) + reach
    j0 = max(math.floor((lo[0] - grid.x0) / s), 0)
    j1 = min(math.floor((hi[0] - grid.x0) / s) + 1, grid.cols)
    i0 = max(math.floor((lo[1] - grid.y0) / s), 0)
    i1 = min(math.floor((hi[1] - grid.y0) / s) + 1, grid.rows)
    if i0 >= i1 or j0 >= j1:
        return 0.0
    px, py = grid.cell_centre(np.arange(i0, i1)[:, None], np.arange(j0, j1)[None, :])
    px, py = np.broadcast_arrays(px, py)
    ab = b - a
    L2 = float(ab @ ab)
    t = np.zeros_like(px) if L2 == 0 else np.clip(((px - a[0]) * ab[0] + (py - a[1]) * ab[1]) / L2, 0, 1)
    d = np.hypot(px - (a[0] + t * ab[0]), py - (a[1] + t * ab[1]))
    near = d <= reach
    h = np.asarray(obstacle_height)[i0:i1, j0:j1]
    return float(h[near].max(initial=0.0))


def transit(a, b, obstacle_height: np.ndarray, grid: Grid, radius_m: float, margin: float
            ) -> list[np.ndarray]:
    """Waypoints (each (3,) m) from ``a`` to ``b``: climb, cruise, descend, all above the prior DSM.

    The horizontal leg flies at max(z_a, z_b, tallest obstacle within ``radius_m`` of the segment +
    ``margin``); climbs and descents are vertical. The last waypoint is ``b``.

    >>> obst = np.zeros((10, 10)); obst[:, 5] = 60.0  # a wall of towers along x = 10..12 m
    >>> [w.tolist() for w in transit((1, 9, 40), (19, 9, 40), obst, Grid(0, 0, 2, 10, 10), 1, 10)]
    [[1.0, 9.0, 70.0], [19.0, 9.0, 70.0], [19.0, 9.0, 40.0]]
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != (3,) or b.shape != (3,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise InputError(f"transit end points must be finite (x, y, z) in m, got {a} and {b}")
    if np.hypot(*(b[:2] - a[:2])) < 1e-9:
        return [b.copy()]
    z = max(a[2], b[2], corridor_height(a, b, obstacle_height, grid, radius_m) + margin)
    out = []
    if z > a[2] + 1e-9:
        out.append(np.array([a[0], a[1], z]))
    out.append(np.array([b[0], b[1], z]))
    if z > b[2] + 1e-9:
        out.append(b.copy())
    return out


def travel_time(horizontal_m, vertical_m, speed_h: float, speed_v: float):
    """The planner's estimate of a transit's flight time (s): ``horizontal_m`` m across at ``speed_h``
    m/s plus ``vertical_m`` m of climb or descent at ``speed_v`` m/s (floats or arrays that broadcast).
    The one estimate of the descent's time; the simulated flight itself (world.flight) takes the
    larger of the two and turns.

    >>> travel_time(100.0, 30.0, 10.0, 3.0)
    20.0
    """
    return horizontal_m / speed_h + vertical_m / speed_v


def destination(cfg, grid: Grid) -> tuple[float, float]:
    """(x, y) m of the mission's destination: ``mission.destination_x/y``, the area centre by default.

    Raises :class:`InputError` for a destination outside the area of ``grid``.
    """
    m = cfg.mission
    dest = (grid.x0 + grid.width / 2.0 if m.destination_x is None else float(m.destination_x),
            grid.y0 + grid.height / 2.0 if m.destination_y is None else float(m.destination_y))
    if not grid.contains(*dest):
        x_min, y_min, x_max, y_max = grid.bounds
        raise InputError(f"mission destination ({dest[0]:g}, {dest[1]:g}) m is outside the area "
                         f"[{x_min:g}, {x_max:g}] x [{y_min:g}, {y_max:g}] m")
    return dest
