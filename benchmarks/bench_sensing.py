"""Sensing: one 640 x 480 frame -> per-cell pixel counts -> ledger update, at 100 m and 200 m.

Timed: ``count_cells`` (validation of P, fitness, back-projection, per-cell N_pc and N_p) plus
``LevelLedger.add_view`` (best-view update), on one core, over the default 1 km^2 grid of 2 m cells.
Target: under 10 ms per frame. Baseline, in the same run: ``np.copyto`` of the frame's bytes (rgb,
depth and the (12, 480, 640) float32 P). Also shown: the plain NumPy statement of the counts
(``back_project_image`` + ``world_to_flat`` + ``np.bincount``) and closing the level into a
``BeliefGrid`` (``apply_trials`` on every cell with a view).

Run: ``python -m benchmarks sensing``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from benchmarks.harness import Results, best_time, peak_traced_mib
from landsite.belief import BeliefGrid
from landsite.grid import Grid
from landsite.labels import NUM_CLASSES, WEIGHTS
from landsite.sensing.camera import BodyPose, Frame, Intrinsics, camera_to_world
from landsite.sensing.ledger import LevelLedger
from landsite.sensing.trials import count_cells, pixel_cells, pixel_fitness

TARGET_S = 0.010


def best_cpu_time(fn, repeat: int = 15) -> float:
    """Best CPU time (s) of this thread for one call of ``fn``: the one-core cost, even on a busy
    machine where wall time includes waiting for a core."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.thread_time()
        fn()
        best = min(best, time.thread_time() - t0)
    return best


def _frame(h: float, k: Intrinsics) -> Frame:
    pose = BodyPose(500.0, 500.0, h, yaw=0.2, pitch=0.02, roll=-0.01)
    t = camera_to_world(pose)
    u = (np.arange(k.width) - k.cx) / k.fx
    v = (np.arange(k.height) - k.cy) / k.fy
    dz = u[None, :] * t[2, 0] + v[:, None] * t[2, 1] + t[2, 2]  # flat ground z = 0
    depth = (-t[2, 3] / dz).astype(np.float32)
    rgb = np.random.default_rng(1).integers(0, 256, (k.height, k.width, 3), dtype=np.uint8)
    return Frame(rgb, depth, t, k, 0.0, h, pose, frame_id=1)


def _probabilities(k: Intrinsics) -> np.ndarray:
    rng = np.random.default_rng(0)
    p = rng.random((NUM_CLASSES, k.height, k.width), dtype=np.float32) ** 6
    return p / p.sum(axis=0)


def main(results: Results) -> None:
    k = Intrinsics.from_hfov(640, 480, math.pi / 2)
    grid = Grid(0.0, 0.0, 2.0, 500, 500)
    levels = [200.0, 100.0]
    p = _probabilities(k)
    for h in (100.0, 200.0):
        frame = _frame(h, k)
        dst = (np.empty_like(frame.rgb), np.empty_like(frame.depth), np.empty_like(p))

        def copy(frame=frame, dst=dst):
            np.copyto(dst[0], frame.rgb)
            np.copyto(dst[1], frame.depth)
            np.copyto(dst[2], p)

        base = best_time(copy, repeat=15)
        mib = (frame.rgb.nbytes + frame.depth.nbytes + p.nbytes) / 2**20
        results.add(f"np.copyto of the frame's bytes ({mib:.1f} MiB), {h:.0f} m", base)

        ledgers = iter([LevelLedger(grid, levels, tolerance=3.0, n_min_fraction=0.5, rho=0.99)
                        for _ in range(40)])

        level = levels.index(h)

        def update(frame=frame, ledgers=ledgers, level=level):
            counts = count_cells(frame, p, grid)
            next(ledgers).add_view(frame, counts, level)
            return counts

        n_cells = len(update())
        sec = best_time(update, repeat=15)
        cpu = best_cpu_time(update)
        results.add(f"counts + ledger update, {h:.0f} m ({n_cells} cells)", sec, target=TARGET_S,
                    baseline="copyto", baseline_seconds=base, memory_mib=peak_traced_mib(update),
                    note=f"(thread CPU time {cpu * 1e3:.2f} ms; copyto {best_cpu_time(copy) * 1e3:.2f} ms)")

        def reference(frame=frame):
            ids = pixel_cells(frame, grid).ravel()
            fit = pixel_fitness(p, WEIGHTS).ravel() > 0.5
            ok = ids >= 0
            n_pc = np.bincount(ids[ok], minlength=grid.size)
            n_p = np.bincount(ids[ok], weights=fit[ok], minlength=grid.size)
            cells = np.flatnonzero(n_pc)
            return cells, n_pc[cells], n_p[cells]

        ref = best_time(reference, repeat=5)
        results.add(f"  numpy statement of the counts (no validation), {h:.0f} m", ref,
                    baseline="copyto", baseline_seconds=base)

        ledger = LevelLedger(grid, levels, tolerance=3.0, n_min_fraction=0.5, rho=0.99)
        ledger.add_view(frame, count_cells(frame, p, grid), level)
        pending = ledger.pending()

        beliefs = iter([BeliefGrid(np.full(grid.shape, 2.0), np.full(grid.shape, 2.0), n_max=4)
                        for _ in range(6)])

        def close(pending=pending, beliefs=beliefs):
            next(beliefs).apply_trials(pending.cells, pending.outcomes, 0.3, 0.95, 0.1)

        results.add(f"  level close: apply_trials, {h:.0f} m ({len(pending)} trials)",
                    best_time(close, repeat=5), baseline="copyto", baseline_seconds=base)
