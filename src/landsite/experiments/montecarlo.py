"""Evaluation at scale: every strategy on the same seeded missions, on Dask (``landsite evaluate``).

Each mission is a pure function of (strategy, seed, sensor, configuration), :func:`mission_row`: it
flies :func:`landsite.app.fly.fly_mission` and flattens the judged record into one row.
:func:`evaluate` runs the missions of a :class:`Plan` in this process (``workers=0``), on a Dask
``LocalCluster`` of ``workers`` processes, or on any running Dask scheduler (``scheduler``), and
writes into its output directory

* ``evaluation.json`` -- the plan (strategies, seeds, sensor, the whole configuration), which a
  ``--resume`` must match;
* ``missions/<strategy>/<seed>.json`` -- one row per finished mission, written atomically as it
  arrives, so an interrupted evaluation loses at most the missions in flight;
* ``results.parquet`` -- every row, ordered by strategy then seed, with :data:`COLUMNS`;
* ``summary.md`` and the plots (:mod:`landsite.experiments.summary`).

The cores are shared out, never fought over: each worker's missions run on ``threads`` threads
(:func:`threads_per_worker`: the cores divided among the workers, so workers x threads = cores, or
what ``--threads`` says) in torch, in numba and in BLAS. A local worker is started with that many
(``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``, ``OPENBLAS_NUM_THREADS``, ``NUMBA_NUM_THREADS``), and
every mission flies ``segmentation.threads`` and ``render.threads`` at it. The plan's configuration
says one core a mission (``segmentation.threads`` and ``render.threads`` 1), the placement of two
workers on two cores: a row does not depend on how many missions run beside it, and the same seeds
give the same rows on one worker, two, or a cluster (timing columns aside, :data:`TIMING_COLUMNS`).
A mission flown at more threads carries them in its ``config_digest`` (torch may sum in another
order on more threads). A worker that dies has its missions re-run by the scheduler; since rows
are keyed by (strategy, seed) and written once, none is lost or counted twice. The ``omniscient``
floor is always flown beside the strategies asked for: its flight time is every other mission's
``omniscient_time_s``.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from landsite.errors import FileFormatError, InputError, SchedulerError
from landsite.experiments.summary import COLUMNS
from landsite.inputs import parse_json, read_text
from landsite.validate import MAX_SEED, shown, whole_number

#: The strategy flown beside every evaluation: the floor of the flight times.
FLOOR = "omniscient"
#: Layout version of ``evaluation.json``, and its name.
PLAN_VERSION, EVALUATION_PLAN = 1, "evaluation.json"
#: Most missions per strategy of one plan.
MAX_RUNS = 1_000_000


@dataclass(frozen=True)
class Plan:
    """What an evaluation flies: ``strategies`` x ``seeds`` with ``sensor`` under ``config``.

    Attributes
    ----------
    strategies : tuple of str
        Strategy names (:data:`~landsite.app.strategies.STRATEGIES`); the floor is added.
    seeds : tuple of int
    sensor : str
        "bisenet" or "oracle" (strategies without a network ignore it).
    config : dict
        The whole configuration (``Config.model_dump()``) every mission starts from.
    """

    strategies: tuple[str, ...]
    seeds: tuple[int, ...]
    sensor: str
    config: dict

    @classmethod
    def make(cls, strategies, runs: int, seed_start: int, sensor: str, cfg) -> Plan:
        """Check the request and build the plan; :class:`InputError` names the bad value."""
        from landsite.app.parts import SENSORS, check_sensor_available
        from landsite.app.strategies import get_strategy
        from landsite.config import replace

        names = [s.strip() for s in (strategies.split(",") if isinstance(strategies, str) else strategies)]
        if not names or any(not n for n in names):
            raise InputError(f"--strategies must name at least one strategy, got {strategies!r}")
        for n in names:
            get_strategy(n)
        if len(set(names)) != len(names):
            raise InputError(f"--strategies names a strategy twice: {strategies!r}")
        whole_number("--runs", runs, 1, MAX_RUNS)
        whole_number("--seed-start", seed_start, 0, MAX_SEED - runs + 1)  # every seed of the plan a seed
        if sensor not in SENSORS:
            raise InputError(f"--sensor must be one of {', '.join(SENSORS)}, got {sensor!r}")
        if FLOOR not in names:
            names.append(FLOOR)
        cfg = replace(cfg, segmentation={"threads": 1}, render={"threads": 1})  # one core a mission
        for n in names:  # every strategy's configuration is checked before anything flies
            strat = get_strategy(n)
            strat.describe(strat.configure(cfg, None))
            if strat.uses_network:
                check_sensor_available(sensor, cfg)
        return cls(tuple(names), tuple(range(seed_start, seed_start + runs)), sensor, cfg.model_dump())

    def missions(self) -> list[tuple[str, int]]:
        """(strategy, seed) of every mission, seed by seed (a seed's city is built once, then read)."""
        return [(s, seed) for seed in self.seeds for s in self.strategies]

    def identity(self) -> dict:
        """What makes a row of this plan the same as another's: the sensor and the configuration."""
        from landsite.config import validate_config
        from landsite.mission.record import config_digest

        return {"sensor": self.sensor, "config_digest": config_digest(validate_config(self.config))}

    def as_dict(self) -> dict:
        """Plain JSON-able fields (``evaluation.json``)."""
        return {"version": PLAN_VERSION, "strategies": list(self.strategies), "seeds": list(self.seeds),
                **self.identity(), "config": self.config}


def mission_row(strategy: str, seed: int, sensor: str, config: dict, threads: int = 1) -> dict:
    """Fly one mission and return its row (:data:`COLUMNS`): the pure function each worker runs.

    ``threads``: torch's and the ray cast's threads (``segmentation.threads``, ``render.threads``)
    for this mission. An exception inside the mission becomes a row with outcome ``error`` and the
    exception in ``error``, so one broken mission does not stop the evaluation.
    """
    from landsite.app.fly import fly_mission
    from landsite.config import replace, validate_config

    t0 = time.perf_counter()
    try:
        cfg = validate_config(config)
        if (cfg.segmentation.threads, cfg.render.threads) != (threads, threads):
            cfg = replace(cfg, segmentation={"threads": threads}, render={"threads": threads})
        record = fly_mission(cfg, seed, sensor=sensor, strategy=strategy)
    except Exception as exc:  # a row, not a crash: the evaluation goes on
        last = traceback.extract_tb(exc.__traceback__)[-1]
        return _error_row(strategy, seed, sensor,
                          f"{type(exc).__name__}: {exc} ({Path(last.filename).name}:{last.lineno})",
                          time.perf_counter() - t0)
    return row_of(record)


def row_of(record: dict) -> dict:
    """The row of a judged mission record (:func:`~landsite.app.fly.fly_mission`)."""
    site, td, fl = record.get("site"), record.get("touchdown"), record["flight"]
    return _complete({
        "strategy": record["strategy"], "seed": int(record["seed"]), "sensor": record["sensor"],
        "belief": record.get("belief"), "outcome": record["outcome"],
        "touchdown_safe": record.get("site_safe"), "site_truly_safe": record.get("site_truly_safe"),
        "site_cells_safe": record.get("site_cells_safe"),
        "site_cells_safe_touchdown": record.get("site_cells_safe_touchdown"),
        "site_cells": None if site is None else (1 if site.get("patch_half_m") is not None
                                                 else len(site["cells"])),
        "declared_score": None if site is None else site.get("score"),
        "declared_footprint_p": None if site is None else site.get("p_footprint"),
        "declared_clear_p": None if site is None else site.get("p_clear"),
        "declared_time_s": None if site is None else site.get("declared_time_s"),
        "flight_time_s": fl["time_s"], "waited_s": fl.get("waited_s"), "path_m": fl["path_length_m"],
        "energy_j": fl["energy_j"],
        "frames": fl["frames"],
        "distance_to_destination_m": None if td is None else td["distance_to_destination_m"],
        "touchdown_error_m": None if td is None else td["error_m"],
        "touchdown_offset_x_m": None if td is None or td.get("offset_m") is None else td["offset_m"][0],
        "touchdown_offset_y_m": None if td is None or td.get("offset_m") is None else td["offset_m"][1],
        "compute_s": record["compute_s"]["total"], "wall_s": record.get("wall_s"),
        "failed": None if td is None or not td.get("failed") else ",".join(td["failed"]),
        "site_failed": ",".join(record["site_cells_failed"]) if record.get("site_cells_failed") else None,
        "hazards": None if td is None or not td.get("hazards") else ",".join(td["hazards"]),
        "site_hazards": ",".join(record["site_hazards"]) if record.get("site_hazards") else None,
        "error": record.get("error"), "config_digest": record.get("config_digest"),
        "weights_sha256": record.get("weights_sha256"),
    })


def _error_row(strategy: str, seed: int, sensor: str, error: str, wall_s: float | None) -> dict:
    return _complete({"strategy": strategy, "seed": int(seed), "sensor": sensor, "outcome": "error",
                      "error": error, "wall_s": None if wall_s is None else round(wall_s, 4)})


def _complete(row: dict) -> dict:
    """``row`` with every column (None where absent), in :data:`COLUMNS` order; omniscient time later."""
    return {name: row.get(name) for name in COLUMNS}


# --------------------------------------------------------------------------------------------
# The evaluation folder
# --------------------------------------------------------------------------------------------


def _row_path(out: Path, strategy: str, seed: int) -> Path:
    return out / "missions" / strategy / f"{seed}.json"


def read_rows(out: str | Path) -> dict[tuple[str, int], dict]:
    """The rows saved in an evaluation folder, by (strategy, seed); :class:`FileFormatError` names a
    row that is not a regular file of JSON, of a column of the wrong type, or of another mission."""
    out = Path(out)
    rows = {}
    for path in sorted((out / "missions").glob("*/*.json")):
        again = "delete it and --resume to fly that mission again"
        try:
            row = parse_json(read_text(path, "mission row", ROW_LIMIT), f"mission row {shown(str(path))}")
        except FileFormatError as exc:
            raise FileFormatError(f"{exc}; {again}") from None
        bad = _bad_column(row)
        if bad is not None:
            raise FileFormatError(f"mission row {shown(str(path))}: {bad}; {again}")
        key = (row["strategy"], row["seed"])
        if not path.stem.isdigit() or key != (path.parent.name, int(path.stem)):
            raise FileFormatError(f"mission row {shown(str(path))} holds {key}, not its own mission; {again}")
        rows[key] = _complete(row)
    return rows


#: Largest mission row file (bytes).
ROW_LIMIT = 1 << 20
#: The JSON values each Arrow type of :data:`COLUMNS` takes (besides null).
_KINDS = {"string": (str,), "int64": (int,), "double": (int, float), "bool": (bool,)}


def _bad_column(row) -> str | None:
    """What is wrong with a saved row (not an object, a column of the wrong type, an integer that
    does not fit int64, no strategy or seed), or None."""
    if not isinstance(row, dict):
        return f"it holds {type(row).__name__}, not an object"
    for name, (kind, _) in COLUMNS.items():
        v = row.get(name)
        if v is None:
            if name in ("strategy", "seed", "outcome"):
                return f"{name!r} is missing"
            continue
        if not isinstance(v, _KINDS[kind]) or (isinstance(v, bool) and kind != "bool") or (
                kind == "int64" and not -2**63 <= v < 2**63) or (kind == "double" and not math.isfinite(v)):
            return f"{name!r} = {shown(v, 40)} is not of its column's type ({kind})"
    return None


def _check_folder(out: Path, plan: Plan, resume: bool) -> dict | None:
    """The saved plan of ``out`` (None for a fresh folder); refuses another evaluation's folder."""
    saved_path = out / EVALUATION_PLAN
    if not saved_path.exists():
        if resume:
            raise InputError(f"--resume: {str(out)!r} holds no evaluation to continue")
        return None
    saved = parse_json(read_text(saved_path, "evaluation plan"), shown(str(saved_path)))
    if not isinstance(saved, dict) or not all(
            isinstance(saved.get(k), list) and all(isinstance(v, t) and not isinstance(v, bool)
                                                   for v in saved[k])
            for k, t in (("strategies", str), ("seeds", int))):
        raise FileFormatError(f"{shown(str(saved_path))} is not an evaluation plan (strategies and seeds)")
    mine = plan.identity()
    for key, value in mine.items():
        if saved.get(key) != value:
            raise InputError(f"--out {str(out)!r} holds another evaluation ({key} {saved.get(key)!r}, "
                             f"this one {value!r}); nothing was changed: choose another --out")
    if not resume:
        done = len(read_rows(out))
        raise InputError(f"--out {str(out)!r} already holds this evaluation ({done} missions flown): "
                         "continue it with --resume, or choose another --out")
    return saved


# --------------------------------------------------------------------------------------------
# Running
# --------------------------------------------------------------------------------------------


@dataclass
class Outcome:
    """What :func:`evaluate` did: every row of the plan (with ``omniscient_time_s``), how many
    missions it flew now, the files it wrote, and the threads each mission had."""

    rows: list[dict]
    flown: int
    files: dict[str, Path]
    threads: int = 1

    @property
    def errors(self) -> list[dict]:
        """Rows of missions that raised instead of ending."""
        return [r for r in self.rows if r["outcome"] == "error"]


def evaluate(plan: Plan, out: str | Path, *, workers: int = 2, scheduler: str | None = None,
             resume: bool = False, progress: Callable[[int, int, dict | None], None] | None = None,
             connect_timeout_s: float = 10.0, overwrite: bool = False, threads: int | None = None) -> Outcome:
    """Fly the missions of ``plan`` not yet in ``out``, then write ``results.parquet`` and the summary.

    Parameters
    ----------
    plan : Plan
    out : path
        The evaluation folder (see the module docstring), written by one evaluation at a time
        (:func:`landsite.files.output_dir`); a folder of another evaluation, or one that is not
        empty and holds none, is refused before anything flies.
    workers : int
        0: fly in this process (no Dask); K >= 1: a Dask ``LocalCluster`` of K processes, at most
        :func:`max_workers` (more processes than cores only wait).
    scheduler : str, optional
        Address of a running Dask scheduler to use instead (its workers need landsite installed).
    resume : bool
        Continue the evaluation in ``out``: missions already there are not flown again (rows of
        ``error`` missions are). The plan may add seeds or strategies to it; its sensor and
        configuration must be the same.
    progress : callable(done, total, row), optional
        Called once before the first mission (row None) and after every mission.
    connect_timeout_s : float
        How long to wait for ``scheduler`` to answer (s).
    overwrite : bool
        Write into an ``out`` another command wrote (:func:`landsite.files.output_dir`).
    threads : int, optional
        Threads of each worker's missions (torch, numba, BLAS); default :func:`threads_per_worker`.

    ``results.parquet``, ``summary.md`` and the plots are replaced as one set when every mission
    has flown (:func:`landsite.files.staged_set`): a failure leaves the previous set whole.
    """
    from landsite.experiments.summary import EVALUATION_FILES, write_summary
    from landsite.files import output_dir, write_json_atomic

    limit = max_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or not 0 <= workers <= limit:
        raise InputError(f"--workers must be an integer in [0, {limit}] (0: in this process; at most the "
                         f"{limit} CPU cores here, one mission a core), got {workers!r}")
    threads = threads_per_worker(workers, threads, scheduler is not None)
    with output_dir(out, command="evaluate", owns=(EVALUATION_PLAN, "missions", *EVALUATION_FILES),
                    overwrite=overwrite) as out:  # one evaluation writes into a folder at a time
        saved = _check_folder(out, plan, resume)
        if saved is not None:  # a resume may grow the plan: keep the union
            plan = Plan(tuple(dict.fromkeys([*saved["strategies"], *plan.strategies])),
                        tuple(sorted(set(saved["seeds"]) | set(plan.seeds))), plan.sensor, plan.config)
        write_json_atomic(out / EVALUATION_PLAN, plan.as_dict())
        rows = {k: r for k, r in read_rows(out).items() if r["outcome"] != "error"}
        todo = [m for m in plan.missions() if m not in rows]
        total = len(plan.missions())
        report = progress or (lambda done, total, row: None)
        done = total - len(todo)
        report(done, total, None)

        def take(row: dict) -> None:
            nonlocal done
            write_json_atomic(_row_path(out, row["strategy"], row["seed"]), row)
            rows[row["strategy"], row["seed"]] = row
            done += 1
            report(done, total, row)

        if todo:
            if workers == 0 and scheduler is None:
                for strategy, seed in todo:
                    take(mission_row(strategy, seed, plan.sensor, plan.config, threads))
            else:
                _run_dask(todo, plan, take, workers, scheduler, connect_timeout_s, threads)
        ordered = [with_floor(rows[m], rows) for m in sorted(plan.missions(), key=_order(plan))]
        files = write_summary(out, ordered, plan, placement(workers, threads, scheduler))
    return Outcome(ordered, len(todo), files, threads)


def max_workers() -> int:
    """The most local Dask workers an evaluation starts: the CPU cores of this machine."""
    return max(os.cpu_count() or 1, 1)


#: Most threads a mission may be given (the bound of ``render.threads``).
MAX_THREADS = 256


def threads_per_worker(workers: int, threads: int | None = None, remote: bool = False) -> int:
    """Threads of each worker's missions: ``threads`` when given (1 .. :data:`MAX_THREADS`), else the
    cores of this machine shared out among ``workers`` (0: this process alone, every core), at least
    one; on a ``remote`` scheduler's workers, whose cores are not these, one.

    >>> threads_per_worker(2, remote=True), threads_per_worker(1, 3)
    (1, 3)
    """
    if threads is not None:
        if isinstance(threads, bool) or not isinstance(threads, int) or not 1 <= threads <= MAX_THREADS:
            raise InputError(f"--threads must be an integer in [1, {MAX_THREADS}] (threads of each "
                             f"worker's missions), got {threads!r}")
        return threads
    if remote:
        return 1
    return max(1, max_workers() // max(workers, 1))


def placement(workers: int, threads: int, scheduler: str | None = None) -> str:
    """Where the missions flew, in words: workers x threads and the cores (``summary.md``, the CLI)."""
    per = f"{threads} thread{'s' * (threads > 1)} each (torch, numba, BLAS)"
    if scheduler is not None:
        return f"the workers of scheduler {scheduler}, {per}"
    if workers == 0:
        return (f"this process, {threads} thread{'s' * (threads > 1)} (torch and numba; BLAS as the "
                f"process has it), on {max_workers()} cores")
    return f"{workers} worker{'s' * (workers > 1)} x {per}, on {max_workers()} cores"


def worker_environment(threads: int) -> dict[str, int]:
    """The environment a local worker starts with so that its libraries use ``threads`` threads."""
    return {name: threads for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                       "NUMBA_NUM_THREADS")}


#: What Dask's nanny sets by default and a mission's worker must not have: glibc then gives freed
#: memory back to the system above 64 KiB, and a mission, which allocates and frees frame-sized
#: arrays all the time, pays page faults for each (a frame cost 1.4x its compute in one process).
_UNWANTED_WORKER_ENVIRONMENT = ("MALLOC_TRIM_THRESHOLD_",)


@contextlib.contextmanager
def kept_environment(names) -> Iterator[None]:
    """Put the environment variables ``names`` back as they were when the block ends, however it
    ends: Dask's nannies set a worker's environment in this process's own ``os.environ``, and numba
    here would find there a thread count it cannot change once its threads run."""
    saved = {name: os.environ.get(name) for name in names}
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def local_worker_settings(threads: int) -> dict:
    """The Dask configuration a local worker process starts under: the environment of
    :func:`worker_environment` (without what :data:`_UNWANTED_WORKER_ENVIRONMENT` names), and no
    statistical profiler (it samples the worker's threads every 10 ms, which a mission of pure-Python
    planning pays in its compute)."""
    from landsite.errors import require

    require("distributed", "experiments")  # its defaults join dask's configuration when it loads
    import dask

    environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
               if k not in _UNWANTED_WORKER_ENVIRONMENT}
    return {"distributed.nanny.pre-spawn-environ": {**environ, **worker_environment(threads)},
            "distributed.worker.profile.enabled": False}


def _order(plan: Plan):
    rank = {s: n for n, s in enumerate(plan.strategies)}
    return lambda m: (rank[m[0]], m[1])


def with_floor(row: dict, rows: dict[tuple[str, int], dict]) -> dict:
    """``row`` with ``omniscient_time_s``: the floor's flight time on the same seed, when it landed."""
    floor = rows.get((FLOOR, row["seed"]))
    t = None if floor is None or floor["outcome"] != "landed" else floor["flight_time_s"]
    return {**row, "omniscient_time_s": t}


def _run_dask(todo, plan: Plan, take, workers: int, scheduler: str | None, timeout: float,
              threads: int) -> None:
    """Fly ``todo`` on Dask, handing each row to ``take`` as it arrives (in this process)."""
    with kept_environment(worker_environment(threads)):  # what the nannies set here goes again
        _fly_on_dask(todo, plan, take, workers, scheduler, timeout, threads)


def _fly_on_dask(todo, plan: Plan, take, workers: int, scheduler: str | None, timeout: float,
                 threads: int) -> None:
    import logging

    from landsite.errors import require

    require("distributed", "experiments")
    import dask
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        with dask.config.set(local_worker_settings(threads)):  # read when a worker process starts
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=logging.ERROR)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SchedulerError(f"--scheduler {scheduler!r} does not answer ({type(exc).__name__}: {exc}); "
                                 "start one with `dask scheduler`, or leave --scheduler out") from None
    try:
        futures = {client.submit(mission_row, s, seed, plan.sensor, plan.config, threads, pure=False,
                                 key=f"landsite-mission-{s}-{seed}-{time.time_ns()}"): (s, seed)
                   for s, seed in todo}
        try:
            for fut in as_completed(futures):
                s, seed = futures[fut]
                try:
                    row = fut.result()
                except Exception as exc:  # the scheduler gave up on it (e.g. it kept killing workers)
                    row = _error_row(s, seed, plan.sensor, f"{type(exc).__name__}: {exc}", None)
                take(row)
        finally:
            client.cancel(list(futures))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
