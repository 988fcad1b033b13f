"""The evaluation harness (``landsite evaluate``) with the BiSeNet sensor: missions per hour, the
flight computer's compute per frame, and the Dask overhead, each against a baseline of the same run.

Every run flies the same plan: strategy ``ours`` and the ``omniscient`` floor beside it, on
:data:`SEEDS` small cities (:data:`CITY_M` m) with the BiSeNet sensor (the network is what costs a
frame). The cities are generated once into a private cache before anything is timed, so every run
reads them warm. Measured in one run:

* **plain loop**: :func:`landsite.experiments.montecarlo.mission_row` over the plan's missions in
  this process at one thread, nothing written: one process alone, the floor of what any harness
  does on one core;
* **two plain loops side by side**: the same missions split between two processes at one thread
  each, no Dask: what two missions cost each other on this machine's cores, memory and caches
  alone, the floor of any two-worker harness;
* **evaluate** on a fresh ``LocalCluster`` (its start included, as a user's run pays it), writing
  every row, the parquet file, the summary and the plots: 1 worker (all cores), 2 workers at their
  share (:func:`~landsite.experiments.montecarlo.threads_per_worker`, workers x threads = cores:
  the default), 2 workers at all cores each (``--threads`` = cores), and the evaluation as it was
  before it shared the cores out: 2 workers at all cores each under Dask's own worker defaults (its
  nanny's allocator trim, its profiler; :func:`~landsite.experiments.montecarlo.local_worker_settings`
  says why they go);
* the flight computer's **compute per frame** (the rows' ``compute_s`` over their frames) of each
  run against the plain loop's: what sharing the cores costs a mission;
* **missions per hour** of the default against the two oversubscribed runs, the **overhead** per
  mission of the 1-worker run over the plain loop, and the **scaling efficiency** of the default,
  (its rate) / (workers x the plain loop's rate).

Run: ``python -m benchmarks evaluate``.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from unittest import mock

from benchmarks.harness import Results

SEEDS = 12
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
    from landsite.experiments.montecarlo import Plan, evaluate, max_workers, mission_row
    from landsite.sim.embedded import EmbeddedSimulator

    cfg = load_config(overrides={"city": {"size_m": CITY_M}})
    plan = Plan.make(["ours"], SEEDS, SEED_START, "bisenet", cfg)
    for seed in plan.seeds:  # generate and cache the cities: every timed run reads them warm
        EmbeddedSimulator(load_config(overrides={"city": {"size_m": CITY_M}}), seed)
    n = len(plan.missions())
    t0 = time.perf_counter()
    rows = [mission_row(s, seed, plan.sensor, plan.config) for s, seed in plan.missions()]
    loop = time.perf_counter() - t0
    _check(rows)
    results.add(f"evaluate: plain loop, {n} missions, 1 thread", loop,
                note=f"{n / loop * 3600:.0f} missions/h, {loop / n:.2f} s per mission")
    per_frame = _compute_per_frame(rows)
    results.add("evaluate: plain loop, compute per frame", per_frame)
    floor = _side_by_side(plan)
    results.add("evaluate: two plain loops side by side, compute per frame", _compute_per_frame(floor),
                baseline="plain loop", baseline_seconds=per_frame)
    cores = max_workers()
    rates = {}
    runs = ((1, None, "their share"), (2, None, "their share"), (2, cores, "their share"),
            (2, cores, "Dask's defaults"))
    for workers, threads, settings in runs:
        t0 = time.perf_counter()
        with _worker_settings(settings):
            outcome = evaluate(plan, tmp / f"eval-{workers}-{threads}-{len(rates)}", workers=workers,
                               threads=threads)
        wall = time.perf_counter() - t0
        _check(outcome.rows)
        rates[workers, threads, settings] = n / wall * 3600
        label = (f"{workers} worker{'s' * (workers > 1)} x {outcome.threads} "
                 f"thread{'s' * (outcome.threads > 1)}{'' if settings == 'their share' else ', ' + settings}")
        results.add(f"evaluate: {label}, {n} missions", wall, baseline="plain loop", baseline_seconds=loop,
                    note=f"{rates[workers, threads, settings]:.0f} missions/h")
        results.add(f"evaluate: {label}, compute per frame", _compute_per_frame(outcome.rows),
                    baseline="plain loop", baseline_seconds=per_frame)
        if workers == 1:
            results.add("evaluate: Dask overhead per mission (1 worker - loop)", (wall - loop) / n,
                        baseline="loop per mission", baseline_seconds=loop / n)
    default = rates[2, None, "their share"]
    shared, before = rates[2, cores, "their share"], rates[2, cores, "Dask's defaults"]
    print(f"evaluate: 2 workers at their share of the {cores} cores fly {default / shared:.2f}x the missions "
          f"an hour of 2 workers at {cores} threads each, {default / before:.2f}x those of the evaluation "
          f"before (2 workers at {cores} threads, Dask's worker defaults); scaling efficiency "
          f"{default / (2 * n / loop * 3600):.2f} of two plain loops")


@contextlib.contextmanager
def _worker_settings(settings: str):
    """``their share``: local workers as landsite starts them; ``Dask's defaults``: as the evaluation
    started them before it set them (Dask's own nanny environment, allocator trim and profiler
    included, with only the thread counts set)."""
    from landsite.experiments import montecarlo

    if settings == "their share":
        yield
        return
    import dask

    def before(threads: int) -> dict:
        environ = dask.config.get("distributed.nanny.pre-spawn-environ")
        return {"distributed.nanny.pre-spawn-environ": {**environ, **montecarlo.worker_environment(threads)}}

    with mock.patch.object(montecarlo, "local_worker_settings", before):
        yield


def _side_by_side(plan) -> list[dict]:
    """The plan's missions flown by two plain processes at once (one thread each, no Dask): what two
    missions cost each other on this machine's cores, memory and caches alone."""
    from landsite.experiments.montecarlo import kept_environment, worker_environment

    missions = plan.missions()
    halves = [missions[0::2], missions[1::2]]
    with kept_environment(worker_environment(1)):
        os.environ.update({k: str(v) for k, v in worker_environment(1).items()})  # the children read them
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
            parts = list(pool.map(_fly, halves, [plan.sensor] * 2, [plan.config] * 2))
    rows = [r for part in parts for r in part]
    _check(rows)
    return rows


def _fly(missions, sensor: str, config: dict) -> list[dict]:
    from landsite.experiments.montecarlo import mission_row

    return [mission_row(s, seed, sensor, config) for s, seed in missions]


def _check(rows: list[dict]) -> None:
    bad = [r for r in rows if r["outcome"] == "error"]
    if bad:
        raise RuntimeError(f"a benchmark mission failed: {bad[0]['error']}")


def _compute_per_frame(rows: list[dict]) -> float:
    """Seconds of the flight computer per frame over the rows that took frames."""
    flown = [r for r in rows if r["frames"]]
    return sum(r["compute_s"] for r in flown) / sum(r["frames"] for r in flown)


if __name__ == "__main__":
    main(Results())
