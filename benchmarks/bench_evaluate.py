"""The evaluation harness (``landsite evaluate``): missions per hour at 1 and 2 Dask workers, the
scaling efficiency, and the per-mission overhead of the Dask path against a plain loop.

Every run flies the same plan: strategy ``ours`` and the ``omniscient`` floor beside it, on
:data:`SEEDS` small cities (:data:`CITY_M` m) with the oracle sensor, each mission on one core as
the harness pins it. The cities are generated once into a private cache before anything is timed,
so every run reads them warm. Measured in one run:

* **plain loop**: :func:`landsite.experiments.montecarlo.mission_row` over the plan's missions in
  this process, nothing written: the floor of what any harness can do on one core;
* **evaluate, 1 worker** and **2 workers**: :func:`~landsite.experiments.montecarlo.evaluate` on a
  fresh ``LocalCluster`` (its start included, as a user's run pays it), writing every row, the
  parquet file, the summary and the plots;
* the **overhead** per mission of the 1-worker run over the plain loop, and the **scaling
  efficiency** of 2 workers: (rate at 2 workers) / (2 x rate at 1 worker). On a 2-core machine the
  second worker competes with the scheduler and the plots for the same cores;
* the flight computer's **compute per frame** (the rows' ``compute_s`` over their frames) of each
  run against the plain loop's: what sharing the cores costs each mission (the workers get
  :func:`~landsite.experiments.montecarlo.threads_per_worker` threads each; the loop one).

Run: ``python -m benchmarks evaluate``.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from benchmarks.harness import Results

SEEDS = 6
CITY_M = 300.0
SEED_START = 30000


def main(results: Results) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        old = os.environ.get("LANDSITE_CACHE")
        os.environ["LANDSITE_CACHE"] = str(tmp / "cache")  # the workers inherit it
        try:
            _measure(results, tmp)
        finally:
            if old is None:
                os.environ.pop("LANDSITE_CACHE", None)
            else:
                os.environ["LANDSITE_CACHE"] = old


def _measure(results: Results, tmp: Path) -> None:
    from landsite.config import load_config
    from landsite.experiments.montecarlo import Plan, evaluate, mission_row
    from landsite.sim.embedded import EmbeddedSimulator

    cfg = load_config(overrides={"city": {"size_m": CITY_M}})
    plan = Plan.make(["ours"], SEEDS, SEED_START, "oracle", cfg)
    for seed in plan.seeds:  # generate and cache the cities: every timed run reads them warm
        EmbeddedSimulator(load_config(overrides={"city": {"size_m": CITY_M}}), seed)
    n = len(plan.missions())
    t0 = time.perf_counter()
    rows = [mission_row(s, seed, plan.sensor, plan.config) for s, seed in plan.missions()]
    loop = time.perf_counter() - t0
    bad = [r for r in rows if r["outcome"] == "error"]
    if bad:
        raise RuntimeError(f"a benchmark mission failed: {bad[0]['error']}")
    results.add(f"evaluate: plain loop, {n} missions", loop,
                note=f"{n / loop * 3600:.0f} missions/h, {loop / n:.2f} s per mission")
    per_frame = _compute_per_frame(rows)
    results.add("evaluate: plain loop, compute per frame", per_frame)
    rates = {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        outcome = evaluate(plan, tmp / f"eval-{workers}", workers=workers)
        wall = time.perf_counter() - t0
        if outcome.errors:
            raise RuntimeError(f"a benchmark mission failed: {outcome.errors[0]['error']}")
        rates[workers] = n / wall * 3600
        results.add(f"evaluate: {workers} worker{'s' * (workers > 1)}, {n} missions", wall,
                    baseline="plain loop", baseline_seconds=loop,
                    note=f"{rates[workers]:.0f} missions/h")
        results.add(f"evaluate: {workers} worker{'s' * (workers > 1)} x {outcome.threads} thread"
                    f"{'s' * (outcome.threads > 1)}, compute per frame", _compute_per_frame(outcome.rows),
                    baseline="plain loop", baseline_seconds=per_frame)
    one = next(r for r in results.rows if r.name.startswith("evaluate: 1 worker"))
    results.add("evaluate: Dask overhead per mission (1 worker - loop)", (one.seconds - loop) / n,
                baseline="loop per mission", baseline_seconds=loop / n)
    print(f"evaluate: scaling efficiency at 2 workers {rates[2] / (2 * rates[1]):.2f} "
          f"({os.cpu_count()} cores)")


def _compute_per_frame(rows: list[dict]) -> float:
    """Seconds of the flight computer per frame over the rows that took frames."""
    flown = [r for r in rows if r["frames"]]
    return sum(r["compute_s"] for r in flown) / sum(r["frames"] for r in flown)


if __name__ == "__main__":
    main(Results())
