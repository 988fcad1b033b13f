"""Belief grid: whole-grid exceedance and one level's apply_trials on a 500 x 500 grid (issue 2).

A 500 x 500 grid (n_max = 6) after 5 levels on every cell with theta > 0 and a sensor-error term (hit 0.9,
false alarm 0.05), so every cell is a 6-component mixture:

- ``exceedance`` of the whole grid at a kappa never asked before (cold), for a label-table prior
  (11 distinct priors) and for a prior that differs in every cell, against a vectorised
  per-component ``scipy.special.betainc`` mixture; and the refresh after one level of 20,000 cells;
- ``apply_trials`` for 20,000 cells (the 5th trial of each), against ``np.copyto`` of the bytes the
  call reads and writes.
"""

from __future__ import annotations

import time

import numpy as np
from scipy import special

from benchmarks.harness import Results, best_time, peak_traced_mib
from landsite.belief import BeliefGrid

SHAPE = (500, 500)
N_MAX = 6
LEVEL_CELLS = 20_000
LEVELS = [(0.0, 0.9, 0.05), (0.3, 0.9, 0.05), (0.4, 0.92, 0.05), (0.5, 0.95, 0.04), (0.5, 0.95, 0.04)]


def per_component_exceedance(grid: BeliefGrid, kappa: float) -> np.ndarray:
    """The baseline: one betainc per mixture component, vectorised over cells and components."""
    n = grid.trial_counts()[..., None]
    m = np.arange(grid.n_max + 1)
    live = m <= n
    a = grid.alpha0[..., None] + m
    b = grid.beta0[..., None] + np.where(live, n - m, 0)
    return np.sum(np.where(live, grid.weights * special.betainc(b, a, 1.0 - kappa), 0.0), axis=-1)


def _priors(rng, distinct: bool) -> tuple[np.ndarray, np.ndarray]:
    if distinct:
        return rng.uniform(0.5, 20.0, SHAPE), rng.uniform(0.5, 20.0, SHAPE)
    table = rng.uniform(0.5, 20.0, (11, 2))
    labels = rng.integers(0, 11, SHAPE)
    return table[labels, 0], table[labels, 1]


def _grid(rng, a, b, levels) -> BeliefGrid:
    grid = BeliefGrid(a, b, N_MAX)
    every = np.arange(a.size)
    for theta, hit, fa in levels:
        grid.apply_trials(every, rng.integers(0, 2, a.size), theta, hit, fa)
    return grid


def _exceedance(results: Results, grid: BeliefGrid, label: str) -> None:
    t0 = time.perf_counter()
    grid.exceedance(0.5)  # first call: also scans the priors for distinct values, once per grid
    first = time.perf_counter() - t0
    kappas = iter(np.linspace(0.2, 0.8, 64))  # a fresh kappa per call: nothing cached
    fast = best_time(lambda: grid.exceedance(float(next(kappas))), repeat=7)
    base = best_time(lambda: per_component_exceedance(grid, 0.55), repeat=3)
    err = np.max(np.abs(grid.exceedance(0.55) - per_component_exceedance(grid, 0.55)))
    mem = peak_traced_mib(lambda: grid.exceedance(float(next(kappas))))
    results.add(f"belief exceedance 500x500x6 cold ({label})", fast, target=0.150,
                baseline="per-component betainc", baseline_seconds=base, memory_mib=mem,
                note=f"max |diff| {err:.1e}; first call {first * 1e3:.0f} ms")


def _level(rng, grid: BeliefGrid) -> tuple[list[float], list[float], list[float]]:
    """Time 2 x 12 levels of 20,000 disjoint cells (each cell's 5th, then 6th trial), every other
    one with its cells sorted, the others shuffled."""
    grid.exceedance(0.5)
    sets = [cells for _ in range(2) for cells in
            np.split(rng.permutation(grid.alpha0.size)[: 12 * LEVEL_CELLS], 12)]
    sorted_times, shuffled_times, refresh_times = [], [], []
    theta, hit, fa = LEVELS[4]
    for k, cells in enumerate(sets):
        cells = cells if k % 2 else np.sort(cells)
        outcomes = rng.integers(0, 2, cells.size)
        t0 = time.perf_counter()
        grid.apply_trials(cells, outcomes, theta, hit, fa)
        t1 = time.perf_counter()
        grid.exceedance(0.5)  # cached: recomputes only the touched cells
        t2 = time.perf_counter()
        (shuffled_times if k % 2 else sorted_times).append(t1 - t0)
        refresh_times.append(t2 - t1)
    return sorted_times[1:], shuffled_times, refresh_times[1:]


def main(results: Results) -> None:
    rng = np.random.default_rng(20240601)
    per_cell = (N_MAX + 1) * 8 + N_MAX + 4 + 4 + 8 + 8 + 8  # weights, history, N, S, stamp, a0, b0
    src = np.ones(LEVEL_CELLS * per_cell, np.uint8)
    dst = np.empty_like(src)
    copy = best_time(lambda: np.copyto(dst, src), repeat=7)
    for distinct, label in ((False, "label-table prior, 11 distinct"), (True, "distinct prior per cell")):
        a, b = _priors(rng, distinct)
        _exceedance(results, _grid(rng, a, b, LEVELS), label)
        sorted_times, shuffled_times, refresh_times = _level(rng, _grid(rng, a, b, LEVELS[:4]))
        if not distinct:  # apply_trials does not depend on the prior: report it once
            results.add("belief apply_trials 20k cells (sorted)", min(sorted_times), target=0.005,
                        baseline="np.copyto same bytes", baseline_seconds=copy,
                        note=f"{src.nbytes / 2**20:.2f} MiB")
            results.add("belief apply_trials 20k cells (shuffled)", min(shuffled_times), target=0.005,
                        baseline="np.copyto same bytes", baseline_seconds=copy)
        results.add("belief exceedance refresh after a 20k-cell level", min(refresh_times), note=label)
