"""The ground a frame sees: ``estimate_ground`` on a 640 x 480 frame, and the heights above it.

Timed (CPU time of one thread): the estimate (the compiled pass over the pixels that gives one
ground candidate per 32 x 32 tile, and the robust plane fit), and ``GroundPlane.heights`` of every
pixel. Target: under 10 ms per frame for the estimate. Baselines, in the same run: ``np.copyto`` of
the frame's depth (the memory floor) and the straightforward NumPy statement of the candidates
(``back_project_image``, tiles, ``np.nanpercentile`` per tile).

Run: ``python -m benchmarks ground``.
"""

from __future__ import annotations

import math

import numpy as np

from benchmarks.bench_sensing import best_cpu_time
from benchmarks.harness import Results
from landsite.sensing.camera import BodyPose, Intrinsics, back_project_image, camera_to_world
from landsite.sensing.ground import GROUND_QUANTILE, TILE_PX, estimate_ground

TARGET_S = 0.010


def _depth(t: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Flat ground with a grid of 12 m roofs covering about half of the view."""
    u = (np.arange(k.width) - k.cx) / k.fx
    v = (np.arange(k.height) - k.cy) / k.fy
    ray = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((1, 1))), axis=-1) @ t[:3, :3].T
    ground = -t[2, 3] / ray[..., 2]
    roof = (12.0 - t[2, 3]) / ray[..., 2]
    p = t[:3, 3] + roof[..., None] * ray
    on_roof = (np.mod(p[..., 0], 30.0) < 21.0) & (np.mod(p[..., 1], 30.0) < 21.0)
    return np.where(on_roof, roof, ground).astype(np.float32)


def straightforward(depth: np.ndarray, t: np.ndarray, k: Intrinsics) -> np.ndarray:
    """The candidates the plain NumPy way: every point, tiles, a NaN-aware percentile per tile."""
    pts = back_project_image(depth, t, k)
    ty, tx = k.height // TILE_PX, k.width // TILE_PX
    z = pts[..., 2].reshape(ty, TILE_PX, tx, TILE_PX).swapaxes(1, 2).reshape(ty * tx, -1)
    return np.nanpercentile(z, 100 * GROUND_QUANTILE, axis=1, method="lower")


def main(results: Results) -> None:
    k = Intrinsics.from_hfov(640, 480, math.pi / 2)
    for h in (55.0, 120.0):
        truth = camera_to_world(BodyPose(500.0, 500.0, h, yaw=0.2))
        t = camera_to_world(BodyPose(500.0, 500.0, h + 0.6, yaw=0.2, pitch=0.005, roll=-0.004))
        depth = _depth(truth, k)
        dst = np.empty_like(depth)
        floor = best_cpu_time(lambda depth=depth, dst=dst: np.copyto(dst, depth))
        results.add(f"np.copyto of the depth, {h:.0f} m", floor)
        plain = best_cpu_time(lambda depth=depth, t=t: straightforward(depth, t, k), repeat=7)
        results.add(f"straightforward tile percentiles (NumPy), {h:.0f} m", plain)
        g = estimate_ground(depth, t, k, h + 0.6)
        est = best_cpu_time(lambda depth=depth, t=t, h=h: estimate_ground(depth, t, k, h + 0.6))
        results.add(f"estimate_ground, {h:.0f} m ({g.source}, {g.inliers} of {g.tiles} tiles, "
                    f"ground {g.z:+.3f} m)", est, target=TARGET_S, baseline="straightforward",
                    baseline_seconds=plain)
        heights = best_cpu_time(lambda depth=depth, t=t, g=g: g.heights(depth, t, k))
        results.add(f"GroundPlane.heights of every pixel, {h:.0f} m", heights, baseline="np.copyto",
                    baseline_seconds=floor)
