"""The ground a frame sees: a plane fitted to the lowest points of the frame's own depth.

Heights above the ground -- BiSeNet's height channel, and the cells' sensed surface heights that raise
the planner's obstacle map -- must not take the navigation altitude as the ground. The navigation's
vertical error (GNSS, barometric drift) lifts or sinks every pixel of a frame by the same amount, and
its attitude error tilts them all (0.3 degrees is 0.35 m across the half-footprint of a 55 m view):
flat pavement then reads as a step or a car roof. The frame's own depth shows where the ground is, in
the frame's own (navigation) coordinates, so the errors cancel.

:func:`estimate_ground` (one frame, all NumPy):

1. Every pixel is back-projected with its depth and the frame's camera-to-world transform (the
   arithmetic of :func:`landsite.sensing.camera.back_project_image`).
2. The image is cut into :data:`TILE_PX` x :data:`TILE_PX` tiles. A tile with at least
   :data:`MIN_TILE_VALID` of its pixels valid gives one *ground candidate*: its point at the
   :data:`GROUND_QUANTILE` of z. Objects stand on the ground, so a tile with any ground in it gives a
   point of the ground, and a tile covered by a roof, a canopy or a car gives one above it.
3. The *seed* is the lowest candidate that at least :data:`SEED_TILES` candidates lie within
   :data:`COARSE_BAND_M` above, among those within :data:`TOLERANCE_M` of the navigation's ground (the
   camera's z minus its altitude): the lowest surface several tiles share, not a stray low point, and
   neither a roof nor a pit no navigation error could explain.
4. A plane z = c + a (x - x_c) + b (y - y_c) about the camera's nadir point (x_c, y_c) is fitted by
   least squares to the candidates within a band of the current plane (first level at the seed),
   :data:`ITERATIONS` times; the band shrinks from :data:`COARSE_BAND_M` to
   max(:data:`FINE_BAND_M`, 3 robust standard deviations of the inliers' residuals). A ridge of
   :data:`SLOPE_RIDGE_M` of lever per inlier keeps the slope level along a direction the inliers do
   not span (one street seen between roofs).

What it falls back to, and says so (:attr:`GroundPlane.source`):

* ``"plane"``: at least :data:`MIN_PLANE_TILES` inlier tiles and a slope under :data:`MAX_SLOPE`.
* ``"level"``: fewer inliers, or a steeper fit: a level plane at the inliers' median z.
* ``"navigation"``: no valid depth at all (every ray lost, the whole view on water that returns
  nothing), or no seed, or a fitted ground under the camera more than :data:`TOLERANCE_M` from the
  navigation's: the frame's lowest surface is then not the ground but, say, one roof filling the
  view, and the navigation altitude is all there is.

Failure modes, by design: ground that is not one plane inside a footprint (terraces, a sunken plaza
beside a street) is fitted by the plane of its lowest part of at least :data:`SEED_TILES` tiles, and
the rest reads as a step; a
view whose only low surface is a roof within :data:`TOLERANCE_M` of the navigation's ground (a
kiosk filling a view from a few metres) takes the roof for the ground; water that returns depth (as
the embedded camera's does) is ground like any other surface, water that returns none gives no
candidates. The shipped BiSeNet is trained on heights made by this estimator under the configured
navigation error, the fallbacks included (docs/segmentation.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np

from landsite.errors import InputError
from landsite.sensing.camera import Frame, Intrinsics

#: Edge (px) of the square tiles that each give one ground candidate.
TILE_PX = 32
#: Share of a tile's pixels that must have depth for the tile to give a candidate.
MIN_TILE_VALID = 0.25
#: Quantile of a tile's z taken as its ground candidate.
GROUND_QUANTILE = 0.1
#: Fewest candidates the seed must have within the coarse band above it (itself included).
SEED_TILES = 3
#: Half-width (m) of the band around the plane that holds the inliers of the first fits.
COARSE_BAND_M = 1.0
#: Smallest half-width (m) of the band of the last fits.
FINE_BAND_M = 0.25
#: Plane fits (each with the inliers of the previous one).
ITERATIONS = 5
#: Fewest inlier tiles of a plane (fewer: a level ground).
MIN_PLANE_TILES = 8
#: Lever (m) per inlier of the ridge that keeps an unseen slope level.
SLOPE_RIDGE_M = 0.1
#: Steepest plausible ground (rise per metre, about 15 degrees); a steeper fit is taken as level.
MAX_SLOPE = 0.27
#: Largest offset (m) of the estimated ground under the camera from the navigation's ground: more
#: than any navigation's vertical error the estimate corrects, less than the lowest building.
TOLERANCE_M = 3.0

Source = Literal["plane", "level", "navigation", "exact"]


@dataclass(frozen=True)
class GroundPlane:
    """The ground of one frame in its world (navigation) coordinates: z = c + a (x - x_c) + b (y - y_c).

    Attributes
    ----------
    slope : (a, b), rise (m) per metre east and north
    z : float, c: the ground's z (m) under the reference point
    reference : (x_c, y_c), m: the camera's nadir point
    source : "plane", "level" or "navigation" (see the module docstring), or "exact": the world's
        own ground z = 0 seen from the true pose (training data and the exact-height figures only)
    tiles : int, tiles that gave a ground candidate
    inliers : int, candidates the final plane was fitted to (0 for the navigation's)
    rms : float, m: root-mean-square residual of the inliers (0 for the navigation's)
    """

    slope: tuple[float, float]
    z: float
    reference: tuple[float, float]
    source: Source
    tiles: int = 0
    inliers: int = 0
    rms: float = 0.0

    @classmethod
    def navigation(cls, t_wc: np.ndarray, altitude: float, tiles: int = 0) -> GroundPlane:
        """The navigation's ground: level, ``altitude`` m below the camera of ``t_wc``."""
        t = np.asarray(t_wc, dtype=np.float64)
        return cls((0.0, 0.0), float(t[2, 3] - altitude), (float(t[0, 3]), float(t[1, 3])), "navigation",
                   tiles)

    @classmethod
    def exact(cls) -> GroundPlane:
        """The world's flat ground, z = 0: for frames rendered at their true pose (training data)."""
        return cls((0.0, 0.0), 0.0, (0.0, 0.0), "exact")

    def at(self, x, y) -> np.ndarray:
        """The ground's z (m) at world points (x, y) (m), broadcast."""
        a, b = self.slope
        return self.z + a * (np.asarray(x) - self.reference[0]) + b * (np.asarray(y) - self.reference[1])

    def height_row(self, t_wc: np.ndarray) -> tuple[np.ndarray, float]:
        """(row (3,), offset): a pixel's height above this ground is depth x (row . ray) + offset, with
        ray its unit-depth camera ray ((u - cx) / fx, (v - cy) / fy, 1)."""
        t = np.asarray(t_wc, dtype=np.float64)
        a, b = self.slope
        row = t[2, :3] - a * t[0, :3] - b * t[1, :3]
        offset = (t[2, 3] - self.z - a * (t[0, 3] - self.reference[0]) - b * (t[1, 3] - self.reference[1]))
        return row, float(offset)

    def heights(self, depth: np.ndarray, t_wc: np.ndarray, k: Intrinsics) -> np.ndarray:
        """(H, W) float32 height (m) above this ground of each pixel's surface point; NaN where the
        depth is NaN. Only the plane's row of the transform is needed (:meth:`height_row`)."""
        d = np.asarray(depth)
        if d.shape != (k.height, k.width):
            raise InputError(f"depth has shape {d.shape}, expected {(k.height, k.width)}")
        row, offset = self.height_row(t_wc)
        u = (np.arange(k.width) - k.cx) / k.fx
        v = (np.arange(k.height) - k.cy) / k.fy
        dz = (row[0] * u[None, :] + row[1] * v[:, None] + row[2]).astype(np.float32)
        return d.astype(np.float32) * dz + np.float32(offset)

    def as_dict(self) -> dict:
        """The plane as plain JSON-able data."""
        return {"slope": list(self.slope), "z": self.z, "reference": list(self.reference),
                "source": self.source, "tiles": self.tiles, "inliers": self.inliers, "rms": self.rms}


def ground_candidates(depth: np.ndarray, t_wc: np.ndarray, k: Intrinsics) -> np.ndarray:
    """(n, 3) ground candidates (m, world): per tile with enough depth, its point at the ground
    quantile of z (steps 1-2 of the module docstring); one compiled pass over the pixels."""
    d = np.asarray(depth)
    if d.shape != (k.height, k.width):
        raise InputError(f"depth has shape {d.shape}, expected {(k.height, k.width)}")
    t = np.ascontiguousarray(t_wc, dtype=np.float64)
    return _candidates(np.ascontiguousarray(d, dtype=np.float32), t[:3, :3].copy(), t[:3, 3].copy(),
                       k.fx, k.fy, k.cx, k.cy, TILE_PX, MIN_TILE_VALID, GROUND_QUANTILE)


@numba.njit(cache=True, nogil=True)
def _candidates(depth, r, t, fx, fy, cx, cy, tile, min_valid, quantile):  # pragma: no cover - compiled
    """The arithmetic of ``back_project_image``, float64, tile by tile (see :func:`ground_candidates`)."""
    h, w = depth.shape
    ty, tx = (h + tile - 1) // tile, (w + tile - 1) // tile
    out = np.empty((ty * tx, 3))
    zs = np.empty(tile * tile)
    us = np.empty(tile * tile, dtype=np.int64)
    vs = np.empty(tile * tile, dtype=np.int64)
    n = 0
    for by in range(ty):
        for bx in range(tx):
            m = 0
            for v in range(by * tile, min((by + 1) * tile, h)):
                yc = (v - cy) / fy
                for u in range(bx * tile, min((bx + 1) * tile, w)):
                    dd = np.float64(depth[v, u])
                    z = r[2, 0] * ((u - cx) / fx * dd) + r[2, 1] * (yc * dd) + r[2, 2] * dd + t[2]
                    if math.isfinite(z):
                        zs[m] = z
                        us[m] = u
                        vs[m] = v
                        m += 1
            pixels = (min((by + 1) * tile, h) - by * tile) * (min((bx + 1) * tile, w) - bx * tile)
            if m == 0 or m < min_valid * pixels:
                continue
            kq = math.floor(quantile * (m - 1))
            zq = np.partition(zs[:m], kq)[kq]
            q = 0
            while zs[q] != zq:  # a pixel at the quantile
                q += 1
            dd = np.float64(depth[vs[q], us[q]])
            xc, yc = (us[q] - cx) / fx * dd, (vs[q] - cy) / fy * dd
            out[n, 0] = r[0, 0] * xc + r[0, 1] * yc + r[0, 2] * dd + t[0]
            out[n, 1] = r[1, 0] * xc + r[1, 1] * yc + r[1, 2] * dd + t[1]
            out[n, 2] = zs[q]
            n += 1
    return out[:n]


def fit_plane(points: np.ndarray, reference: tuple[float, float],
              level_only: bool = False) -> tuple[float, float, float]:
    """Least-squares plane (a, b, c) of z = c + a (x - x_c) + b (y - y_c) through (n, 3) points, with
    the slope ridge of :data:`SLOPE_RIDGE_M` (``level_only``: a = b = 0, c the mean)."""
    z = points[:, 2]
    if level_only:
        return 0.0, 0.0, float(z.mean())
    dx, dy = points[:, 0] - reference[0], points[:, 1] - reference[1]
    a = np.column_stack([dx, dy, np.ones_like(dx)])
    normal = a.T @ a
    normal[0, 0] += SLOPE_RIDGE_M ** 2 * len(z)
    normal[1, 1] += SLOPE_RIDGE_M ** 2 * len(z)
    sa, sb, c = np.linalg.solve(normal, a.T @ z)
    return float(sa), float(sb), float(c)


def frame_ground(frame: Frame) -> GroundPlane:
    """The ground ``frame`` sees, estimated from its own depth (:func:`estimate_ground`) once and kept
    with the frame."""
    cached = frame.__dict__.get("_ground")
    if cached is None:
        cached = estimate_ground(frame.depth, frame.t_world_camera, frame.intrinsics, frame.altitude)
        object.__setattr__(frame, "_ground", cached)  # a Frame is frozen: this is its one cache
    return cached


def frame_heights(frame: Frame) -> np.ndarray:
    """(H, W) float32 height (m) of each pixel's surface above the ground ``frame`` sees
    (:func:`frame_ground`); NaN where nothing was hit."""
    return frame_ground(frame).heights(frame.depth, frame.t_world_camera, frame.intrinsics)


def estimate_ground(depth: np.ndarray, t_wc: np.ndarray, k: Intrinsics, altitude: float) -> GroundPlane:
    """The ground of a frame from its own depth (see the module docstring).

    Parameters
    ----------
    depth : (H, W) planar depth (m), NaN where nothing was hit
    t_wc : (4, 4) camera-to-world transform of the capture (the navigation's)
    k : Intrinsics
    altitude : float, the navigation's altitude (m) above the ground: the fallback, and the check
    """
    t = np.asarray(t_wc, dtype=np.float64)
    reference = (float(t[0, 3]), float(t[1, 3]))
    nav = GroundPlane.navigation(t, altitude)
    cand = ground_candidates(depth, t, k)
    cand = cand[np.all(np.isfinite(cand), axis=1)]
    n = len(cand)
    if n == 0:
        return nav
    zs = np.sort(cand[:, 2])
    support = np.searchsorted(zs, zs + COARSE_BAND_M, side="right") - np.arange(n)
    seeds = np.flatnonzero((support >= SEED_TILES) & (np.abs(zs - nav.z) <= TOLERANCE_M))
    if not seeds.size:
        return GroundPlane.navigation(t, altitude, n)
    first = int(seeds[0])  # the lowest well-supported candidate no navigation error rules out
    seed = zs[first:first + int(support[first])]
    a = b = 0.0
    c = float(np.median(seed))
    band = COARSE_BAND_M
    inliers = cand[np.abs(cand[:, 2] - c) <= band]
    for it in range(ITERATIONS):
        r = cand[:, 2] - (c + a * (cand[:, 0] - reference[0]) + b * (cand[:, 1] - reference[1]))
        inliers = cand[np.abs(r) <= band]
        if len(inliers) == 0:
            break
        a, b, c = fit_plane(inliers, reference, level_only=it == 0 or len(inliers) < MIN_PLANE_TILES)
        res = inliers[:, 2] - (c + a * (inliers[:, 0] - reference[0]) + b * (inliers[:, 1] - reference[1]))
        mad = float(np.median(np.abs(res - np.median(res))))
        band = COARSE_BAND_M if it == 0 else max(FINE_BAND_M, min(COARSE_BAND_M, 3.0 * 1.4826 * mad))
    source: Source = "plane"
    if len(inliers) < MIN_PLANE_TILES or math.hypot(a, b) > MAX_SLOPE:
        source = "level"
        a = b = 0.0
        c = float(np.median(inliers[:, 2] if len(inliers) else seed))
    if not abs(c - nav.z) <= TOLERANCE_M:
        return GroundPlane.navigation(t, altitude, n)
    res = inliers[:, 2] - (c + a * (inliers[:, 0] - reference[0]) + b * (inliers[:, 1] - reference[1]))
    rms = float(np.sqrt(np.mean(res ** 2))) if len(res) else 0.0
    return GroundPlane((float(a), float(b)), float(c), reference, source, n, len(inliers), rms)

