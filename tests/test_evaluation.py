"""The evaluation harness (landsite.experiments.montecarlo, summary, stats) and `landsite evaluate`.

Budget: about a minute on two free cores: a handful of missions on 100 m cities with the oracle,
flown in this process, on a Dask LocalCluster, through a killed worker and an interrupted run.
"""

from __future__ import annotations

import json
import math
import os
import signal

import numpy as np
import pytest
from scipy import stats

from damage import disk_fills_up
from landsite.app.verdict import evaluate_site, evaluate_touchdown, with_verdict
from landsite.cli import main
from landsite.config import load_config
from landsite.errors import InputError, SchedulerError
from landsite.experiments.montecarlo import (
    Plan,
    evaluate,
    kept_environment,
    local_worker_settings,
    max_workers,
    read_rows,
    row_of,
    threads_per_worker,
    worker_environment,
)
from landsite.experiments.stats import clopper_pearson, clopper_pearson_upper
from landsite.experiments.summary import (
    COLUMNS,
    TIMING_COLUMNS,
    failures,
    read_parquet,
    reliability,
    summarise,
    summary_markdown,
)
from landsite.experiments.touchdown import spreads
from landsite.grid import Grid
from landsite.report.evaluation import plot_failures, plot_touchdowns

TINY = {"city": {"size_m": 100.0}}


def _plan(seeds=(1, 2), strategies="ours") -> Plan:
    return Plan.make(strategies, len(seeds), seeds[0], "oracle", load_config(overrides=TINY))


def run(argv: list[str]) -> int:
    """``landsite`` with ``argv``: its exit status (argparse's own refusals exit at once)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def _semantic(rows: list[dict]) -> list[dict]:
    """Rows without the columns that time this machine."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def _same_missions(rows: list[dict], other: list[dict], digests: bool = True) -> bool:
    """The same missions, timings aside (and the configuration's digest, unless ``digests``)."""
    drop = (*TIMING_COLUMNS, *(() if digests else ("config_digest",)))
    return ([{k: v for k, v in r.items() if k not in drop} for r in rows]
            == [{k: v for k, v in r.items() if k not in drop} for r in other])


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The plan flown in this process, no Dask, one thread a mission (as two workers on two cores
    fly it): the rows every other way must reproduce."""
    out = tmp_path_factory.mktemp("reference")
    result = evaluate(_plan(), out, workers=0, threads=1)
    return out, result


def test_every_mission_once_with_the_floor_and_the_files(reference):
    out, result = reference
    # GIVEN ours on seeds 1, 2: THEN the omniscient floor was flown beside it, seed by seed
    assert [(r["strategy"], r["seed"]) for r in result.rows] == [("ours", 1), ("ours", 2),
                                                                 ("omniscient", 1), ("omniscient", 2)]
    for name in ("results.parquet", "summary.md", "time_to_land.png", "reliability.png", "outcomes.png",
                 "failures.png", "touchdowns.png", "evaluation.json"):
        assert (out / name).is_file(), name
    rows = read_parquet(out / "results.parquet")
    assert list(rows[0]) == list(COLUMNS)
    assert _semantic(rows) == _semantic(result.rows)
    floor = {r["seed"]: r["flight_time_s"] for r in rows if r["strategy"] == "omniscient"}
    for r in rows:
        assert r["omniscient_time_s"] == pytest.approx(floor[r["seed"]])
        assert r["outcome"] in ("landed", "no_site", "aborted", "collision")
        if r["outcome"] == "landed":
            assert r["touchdown_safe"] is not None and r["site_cells"] == 9
            assert r["site_truly_safe"] == (r["site_cells_safe"] == 9)
            assert math.hypot(r["touchdown_offset_x_m"], r["touchdown_offset_y_m"]) < 3.0
            assert (r["site_failed"] is None) == r["site_truly_safe"]  # a test failed iff a cell did
    assert all(r["sensor"] == "oracle" for r in rows if r["strategy"] == "ours")
    text = (out / "summary.md").read_text()
    assert "| ours | oracle | 2 |" in text and "Clopper-Pearson" in text
    # the time waiting for the flight computer: in the flight time, and shown apart
    assert all(r["waited_s"] > 0 for r in rows if r["strategy"] == "ours" and r["frames"])
    assert all(r["waited_s"] is None for r in rows if r["strategy"] == "omniscient")
    assert "| median wait | median time less the wait |" in text


def test_a_dask_cluster_gives_the_same_rows(reference, tmp_path):
    _, ref = reference
    # GIVEN two workers on this machine's cores: THEN each has its share of them, and says so
    names = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")
    before = {n: os.environ.get(n) for n in names}
    result = evaluate(_plan(), tmp_path / "cluster", workers=2)
    # AND this process's environment is as it was (the workers' thread counts were theirs alone)
    assert {n: os.environ.get(n) for n in names} == before
    assert result.flown == 4 and result.threads == threads_per_worker(2) == max(1, max_workers() // 2)
    assert _same_missions(result.rows, ref.rows, digests=result.threads == 1)
    assert (f"flown (this run) by 2 workers x {result.threads} thread"
            in (tmp_path / "cluster" / "summary.md").read_text())


def _worker_view() -> tuple:
    import dask

    return (os.environ.get("MALLOC_TRIM_THRESHOLD_"), os.environ.get("NUMBA_NUM_THREADS"),
            dask.config.get("distributed.worker.profile.enabled"))


def test_local_workers_start_without_the_allocator_trim_and_the_profiler():
    # GIVEN Dask's own defaults: its nannies give a worker MALLOC_TRIM_THRESHOLD_ = 64 KiB (a frame
    # then cost a mission 1.4x its compute) and a profiler sampling every 10 ms
    distributed = pytest.importorskip("distributed")
    import dask

    assert "MALLOC_TRIM_THRESHOLD_" in dask.config.get("distributed.nanny.pre-spawn-environ")
    # WHEN a local worker starts under landsite's settings THEN it has neither, and its thread count
    # (the nanny sets the worker's environment in this process's own: it is put back afterwards, or
    # numba here would later find a thread count it cannot change once its threads run)
    before = dict(os.environ)
    with kept_environment(worker_environment(1)):
        with dask.config.set(local_worker_settings(1)):
            cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                               dashboard_address=None)
        try:
            with distributed.Client(cluster) as client:
                assert list(client.run(_worker_view).values()) == [(None, "1", False)]
        finally:
            cluster.close()
    assert dict(os.environ) == before


def test_kept_environment_puts_back_what_a_block_set_or_removed(monkeypatch):
    monkeypatch.setenv("LANDSITE_PROBE_A", "1")
    monkeypatch.delenv("LANDSITE_PROBE_B", raising=False)
    with pytest.raises(KeyError), kept_environment(["LANDSITE_PROBE_A", "LANDSITE_PROBE_B"]):
        os.environ["LANDSITE_PROBE_B"] = "2"
        del os.environ["LANDSITE_PROBE_A"]
        raise KeyError("the block fails")
    assert os.environ["LANDSITE_PROBE_A"] == "1" and "LANDSITE_PROBE_B" not in os.environ


def test_more_threads_a_mission_fly_the_same_missions(reference, tmp_path):
    _, ref = reference
    # GIVEN one process with every core, or --threads 2: the missions are the same, their
    # configuration's digest says at how many threads they flew
    assert threads_per_worker(0) == max_workers() and threads_per_worker(2, 3) == 3
    result = evaluate(_plan(), tmp_path / "two", workers=0, threads=2)
    assert result.threads == 2
    digests = {r["config_digest"] for r in result.rows} - {r["config_digest"] for r in ref.rows}
    assert len(digests) == 1  # ours and the floor fly one configuration, at 2 threads
    assert _same_missions(result.rows, ref.rows, digests=False)
    with pytest.raises(InputError, match=r"--threads must be an integer in \[1, 256\].*got 0"):
        evaluate(_plan(), tmp_path / "none", workers=0, threads=0)


def test_a_killed_worker_loses_no_mission_and_counts_none_twice(reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, ref = reference
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=":0")
    killer = distributed.Client(cluster)
    killed = []

    def kill_one(done, total, row):
        # after the first mission, SIGKILL a worker while it flies another
        if row is not None and not killed:
            busy = [w for w, keys in killer.processing().items() if keys]
            assert busy, "no worker is flying a mission"
            os.kill(killer.run(os.getpid, workers=busy[:1])[busy[0]], signal.SIGKILL)
            killed.append(busy[0])

    try:
        result = evaluate(_plan(), tmp_path / "killed", scheduler=cluster.scheduler_address,
                          progress=kill_one)
    finally:
        killer.close()
        cluster.close()
    assert killed
    keys = [(r["strategy"], r["seed"]) for r in read_parquet(tmp_path / "killed" / "results.parquet")]
    assert sorted(keys) == sorted(set(keys)) == sorted(_plan().missions())
    assert _semantic(result.rows) == _semantic(ref.rows)


def test_resume_after_an_interruption_gives_the_same_results(reference, tmp_path):
    _, ref = reference
    out = tmp_path / "cut"

    def stop_after_two(done, total, row):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        evaluate(_plan(), out, workers=0, threads=1, progress=stop_after_two)
    assert len(read_rows(out)) == 2 and not (out / "results.parquet").exists()
    result = evaluate(_plan(), out, workers=0, threads=1, resume=True)
    assert result.flown == 2
    assert _semantic(read_parquet(out / "results.parquet")) == _semantic(ref.rows)
    # a resume may grow the evaluation: one more seed flies only the new missions
    grown = evaluate(_plan(seeds=(1, 2, 3)), out, workers=0, resume=True)
    assert grown.flown == 2 and len(grown.rows) == 6


def test_bad_requests_are_clear_errors_and_overwrite_nothing(reference, tmp_path, capsys):
    out, _ = reference
    before = (out / "results.parquet").read_bytes()
    with pytest.raises(InputError, match="unknown strategy 'sideways'"):
        _plan(strategies="ours,sideways")
    with pytest.raises(InputError, match=r"--runs must be an integer in \[1, 1000000\], got 0"):
        Plan.make("ours", 0, 1, "oracle", load_config())
    # another evaluation's folder (another configuration) is refused before anything flies
    other = Plan.make("ours", 2, 1, "oracle", load_config(overrides={"city": {"size_m": 120.0}}))
    with pytest.raises(InputError, match="holds another evaluation"):
        evaluate(other, out, workers=0)
    with pytest.raises(InputError, match="already holds this evaluation .* --resume"):
        evaluate(_plan(), out, workers=0)
    assert (out / "results.parquet").read_bytes() == before
    # a folder that holds something else is not an evaluation folder
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    with pytest.raises(InputError, match="holds files `landsite evaluate` does not write \\('notes.txt'\\)"):
        evaluate(_plan(), tmp_path / "mine", workers=0)
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep me"
    # a scheduler that does not answer
    with pytest.raises(SchedulerError, match="does not answer"):
        evaluate(_plan(), tmp_path / "nowhere", scheduler="tcp://127.0.0.1:9", connect_timeout_s=1.0)
    # the CLI says the same in one line, exit 2
    code = run(["evaluate", "--strategies", "ours", "--runs", "0", "--seed-start", "1", "--sensor",
                "oracle", "--out", str(tmp_path / "cli")])
    assert code == 2 and "argument --runs: the value must be an integer in [1, 1000000], got 0" in \
        capsys.readouterr().err
    assert not (tmp_path / "cli").exists()
    # seeds, workers: a fixed-width type or a resource is bounded before anything starts
    for bad, message in ((["--seed-start", str(2**70)], "argument --seed-start: the value must be an "
                                                         "integer in [0, 4294967295]"),
                         (["--seed-start", "4294967295", "--runs", "2"],
                          "--seed-start must be an integer in [0, 4294967294]"),
                         (["--workers", "100000"], "--workers must be an integer in [0, "),
                         (["--threads", "0"], "argument --threads: the value must be an integer in [1, ")):
        args = {"--strategies": "ours", "--runs": "1", "--seed-start": "1", "--sensor": "oracle",
                "--out": str(tmp_path / "cli"), **dict(zip(bad[::2], bad[1::2], strict=True))}
        assert run(["evaluate", *[v for kv in args.items() for v in kv]]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip()) < 300 and err.count("\n") == 1, err
    assert not (tmp_path / "cli").exists()


def test_the_summary_is_replaced_as_one_set_and_other_commands_keep_out(reference, tmp_path, capsys,
                                                                         monkeypatch):
    import shutil

    out = tmp_path / "ev"
    shutil.copytree(reference[0], out)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    # WHEN the disk fills up while the summary of a resume is written THEN the previous set is whole
    disk_fills_up(monkeypatch, after=2)
    with pytest.raises(OSError, match="No space left"):
        evaluate(_plan(), out, workers=0, resume=True)
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    # AND a fly into the evaluation's folder is refused before it flies, naming the owner
    assert main(["fly", "--sensor", "oracle", "--out", str(out)]) == 2
    assert "holds the outputs of `landsite evaluate`, not of `landsite fly`" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


def test_cli_evaluate_resumes_and_reports(tmp_path, capsys):
    conf = tmp_path / "tiny.toml"
    conf.write_text("[city]\nsize_m = 100.0\n")
    args = ["evaluate", "--strategies", "omniscient", "--runs", "2", "--seed-start", "5", "--sensor",
            "oracle", "--config", str(conf), "--workers", "0", "--out", str(tmp_path / "ev")]
    assert main(args) == 0
    cap = capsys.readouterr()
    assert "2/2 omniscient seed 6" in cap.err and "ETA" in cap.err and "omniscient" in cap.out
    threads = max_workers()  # one process: every core (torch and numba), and it says so
    assert f"this process, {threads} thread" in cap.err and f"on {threads} cores" in cap.err
    plan = json.loads((tmp_path / "ev" / "evaluation.json").read_text())
    assert plan["seeds"] == [5, 6] and plan["strategies"] == ["omniscient"]
    assert main(args) == 2 and "--resume" in capsys.readouterr().err
    assert main([*args, "--resume"]) == 0 and "2 already flown" in capsys.readouterr().err


# ---- statistics ----------------------------------------------------------------------------------


@pytest.mark.parametrize(("k", "n"), [(0, 1), (0, 100), (3, 100), (17, 40), (40, 40)])
def test_clopper_pearson_inverts_the_binomial_tail(k, n):
    up = clopper_pearson_upper(k, n)
    if k < n:  # at the bound, k or fewer events have probability 5%
        assert stats.binom.cdf(k, n, up) == pytest.approx(0.05, abs=1e-9)
    else:
        assert up == 1.0
    lo, hi = clopper_pearson(k, n)
    assert lo <= k / n <= hi
    if k > 0:
        assert stats.binom.sf(k - 1, n, lo) == pytest.approx(0.025, abs=1e-9)
    with pytest.raises(InputError, match="must be <= n"):
        clopper_pearson_upper(n + 1, n)


def _row(strategy, seed, outcome, safe=None, truly=None, score=None, t=100.0, floor=50.0):
    return {**dict.fromkeys(COLUMNS), "strategy": strategy, "seed": seed, "sensor": "oracle",
            "outcome": outcome, "touchdown_safe": safe, "site_truly_safe": truly, "declared_score": score,
            "declared_footprint_p": score,
            "flight_time_s": t, "omniscient_time_s": floor, "frames": 10, "compute_s": 1.0, "path_m": 500.0,
            "distance_to_destination_m": 20.0}


def test_summary_says_which_truth_tests_the_unsafe_touchdowns_failed():
    rows = [_row("ours", 1, "landed", True, True, 0.99),
            {**_row("ours", 2, "landed", False, False, 0.98), "failed": "landable,clear"},
            {**_row("ours", 3, "landed", False, False, 0.97), "failed": "no_transient"},
            {**_row("geometric", 1, "landed", False, False), "failed": "flat"},
            _row("geometric", 2, "collision")]
    text = summary_markdown(rows, _plan())
    # THEN one row a strategy with an unsafe touchdown: how many failed each test, in the truth's order
    assert "| strategy | unsafe touchdowns | inside | landable | no transient | flat | clear |" in text
    assert "| ours | 2 | 0 | 1 | 1 | 0 | 1 |" in text and "| geometric | 1 | 0 | 0 | 0 | 1 | 0 |" in text
    # AND without an unsafe touchdown there is no such table
    assert "Why the unsafe touchdowns" not in summary_markdown(rows[:1], _plan())


def test_summary_counts_rates_and_a_lucky_touchdown_as_a_false_accept():
    rows = [_row("ours", 1, "landed", True, True, 0.99), _row("ours", 2, "landed", True, False, 0.98),
            _row("ours", 3, "landed", False, False, 0.97, t=300.0), _row("ours", 4, "no_site", t=900.0),
            _row("ours", 5, "aborted")]
    (s,) = summarise(rows)
    assert s.counts == {"landed_safe": 2, "landed_unsafe": 1, "no_site": 1, "aborted": 1, "collision": 0,
                        "error": 0}
    # seed 2 touched down safely on a site that was not wholly safe: a false accept all the same
    assert (s.declared, s.false_accepts) == (3, 2) and s.seeds["false_accept"] == [2, 3]
    # the unsafe rate is over the declared sites (3), not the missions (5)
    assert s.unsafe_rate == pytest.approx(1 / 3)
    assert s.unsafe_upper95 == pytest.approx(clopper_pearson_upper(1, 3))
    assert s.time_median_s == 100.0 and s.ratio_median == 2.0  # over the landed missions only
    bins = reliability(rows, min_per_bin=1)["ours"]
    assert sum(b.n for b in bins) == 3 and sum(b.safe for b in bins) == 2


def test_summary_says_why_the_declared_sites_were_not_wholly_safe():
    rows = [_row("ours", 1, "landed", True, True, 0.99),
            {**_row("ours", 2, "landed", True, False, 0.99), "site_failed": "no_transient",
             "site_hazards": "person"},
            {**_row("ours", 3, "landed", False, False, 0.99), "site_failed": "landable,clear",
             "failed": "landable"},
            {**_row("geometric", 1, "landed", True, False), "site_failed": "flat,clear"}]
    why = failures(rows)
    none = {"vehicle": 0, "street_furniture": 0, "person": 0}
    assert why["sites"] == {"ours": {"n": 2, "inside": 0, "landable": 1, "no_transient": 1, "flat": 0,
                                     "clear": 1, **none, "person": 1},
                            "geometric": {"n": 1, "inside": 0, "landable": 0, "no_transient": 0, "flat": 1,
                                          "clear": 1, **none}}
    assert list(why["touchdowns"]) == ["ours"] and why["touchdowns"]["ours"]["landable"] == 1
    text = summary_markdown(rows, _plan())
    assert "## Why the declared sites were not wholly safe" in text
    assert "| strategy | sites not wholly safe | inside | landable | no transient | flat | clear |" in text
    assert "| ours | 2 | 0 | 1 | 1 | 0 | 1 | 0 | 0 | 1 |" in text  # and a person on one of them
    assert "| geometric | 1 | 0 | 0 | 0 | 1 | 1 | 0 | 0 | 0 |" in text
    assert "| on it: vehicle | on it: street furniture | on it: person |" in text
    fig = plot_failures(why)
    assert [ax.get_title() for ax in fig.axes] == ["Unsafe touchdowns", "Declared sites not wholly safe"]
    assert "## Why the declared sites" not in summary_markdown(rows[:1], _plan())


def test_the_site_verdict_counts_the_cells_failing_each_test():
    class Judged:
        grid = Grid(0.0, 0.0, 2.0, 4, 4)

        def cells_truth(self, cells, timestamp, tests=False):
            n = len(cells)
            out = {"inside": np.ones(n, bool), "landable": np.array([True, False, True, True]),
                   "no_transient": np.array([True, True, False, False]), "flat": np.ones(n, bool),
                   "clear": np.ones(n, bool)}
            if not tests:
                return np.logical_and.reduce(list(out.values()))
            return {**out, "hazards": [(), (), ("street_furniture", "person"), ("person",)]}

    rec = {"site": {"cells": [[0, 0], [0, 1], [1, 0], [1, 1]], "declared_time_s": 5.0}, "touchdown": None}
    v = evaluate_site(Judged(), rec)
    assert (v.cells, v.safe_at_declaration, v.truly_safe) == (4, 1, False)
    assert v.failed == {"landable": 1, "no_transient": 2}  # the cell failing both counts in each
    assert v.hazards == {"street_furniture": 1, "person": 2}
    judged = with_verdict(rec, None, v)
    assert judged["site_cells_failed"] == {"landable": 1, "no_transient": 2}
    assert row_of({**judged, "strategy": "ours", "seed": 1, "sensor": "oracle", "outcome": "landed",
                   "flight": {"time_s": 1.0, "path_length_m": 1.0, "energy_j": 1.0, "frames": 1},
                   "compute_s": {"total": 0.1}})["site_failed"] == "landable,no_transient"
    assert judged["site_hazards"] == {"street_furniture": 1, "person": 2}


def test_a_planners_own_patch_is_judged_whole_as_it_was_declared():
    # GIVEN a site declared as PX4's planner declares it: a 3.25 m patch, not grid cells
    asked = []

    class Judged:
        grid = Grid(0.0, 0.0, 2.0, 4, 4)

        def cells_truth(self, cells, timestamp, tests=False):
            raise AssertionError("a patch is not judged by the grid cells it touches")

        def square_truth(self, x, y, half, timestamp, tests=False):
            asked.append((x, y, half, timestamp))
            if not tests:
                return np.array([True])
            one, none = np.array([True]), np.array([False])
            return {"inside": one, "landable": one, "no_transient": none, "flat": one, "clear": one,
                    "hazards": [("person",)]}

    rec = {"site": {"cells": [[0, 0], [0, 1], [1, 0], [1, 1]], "x": 2.0, "y": 2.5,
                    "patch_half_m": 1.625, "declared_time_s": 5.0}, "touchdown": {"time_s": 9.0}}
    v = evaluate_site(Judged(), rec)
    # THEN the square itself is judged, at the declaration and at the touchdown: one unit
    assert asked == [(2.0, 2.5, 1.625, 5.0), (2.0, 2.5, 1.625, 9.0)]
    assert (v.cells, v.safe_at_declaration, v.safe_at_touchdown, v.truly_safe) == (1, 0, 1, False)
    assert v.failed == {"no_transient": 1} and v.hazards == {"person": 1}


def test_the_touchdown_offset_is_from_the_ground_the_last_view_saw():
    # GIVEN a judged touchdown 0.3 m east and 0.4 m south of where the last view put the aim
    asked = []

    class Judged:
        def touchdown_truth(self, point):
            return type("T", (), {"safe": True, "failed": (), "majority_label": 4, "hazards": ()})()

        def seen_ground(self, x, y, t):
            asked.append((x, y, t))
            return (x - 1.0, y + 0.5)  # the view's navigation error: 1 m east, 0.5 m south

    td = {"commanded": [10.0, 20.0], "true": [9.3, 20.1, 0.0], "time_s": 40.0, "error_m": 0.71,
          "distance_to_destination_m": 3.0}
    rec = {"site": {"cells": [[0, 0]], "declared_time_s": 31.5}, "touchdown": td}
    v = evaluate_touchdown(Judged(), rec)
    # THEN the offset is the touchdown less that ground, asked at the declaration
    assert asked == [(10.0, 20.0, 31.5)]
    assert v.offset_m == pytest.approx((0.3, -0.4))
    row = row_of({**with_verdict(rec, v), "strategy": "ours", "seed": 1, "sensor": "oracle",
                  "outcome": "landed", "flight": {"time_s": 1.0, "path_length_m": 1.0, "energy_j": 1.0,
                                                  "frames": 1}, "compute_s": {"total": 0.1}})
    assert (row["touchdown_offset_x_m"], row["touchdown_offset_y_m"]) == pytest.approx((0.3, -0.4))
    # AND there is none without a declared site, nor from a simulator that cannot tell
    assert evaluate_touchdown(Judged(), {**rec, "site": None}).offset_m is None
    Judged.seen_ground = lambda self, x, y, t: None
    assert evaluate_touchdown(Judged(), rec).offset_m is None


def test_summary_says_where_the_touchdowns_fell():
    rng = np.random.default_rng(0)
    xy = rng.normal(0.0, [0.2, 0.3], size=(40, 2))
    rows = [{**_row("ours", s, "landed", True, True, 0.99), "touchdown_offset_x_m": float(x),
             "touchdown_offset_y_m": float(y)} for s, (x, y) in enumerate(xy)]
    rows.append(_row("ours", 99, "no_site"))
    found = spreads(rows)
    assert [s.strategy for s in found] == ["ours"] and found[0].n == 40
    np.testing.assert_allclose(found[0].sd_m, xy.std(axis=0, ddof=1))
    r = np.hypot(xy[:, 0], xy[:, 1])
    assert found[0].quantile_m(0.9) == pytest.approx(np.quantile(r, 0.9))
    assert found[0].beyond(0.5) == pytest.approx(np.mean(r > 0.5))
    text = summary_markdown(rows, _plan())
    (mx, my), (sx, sy) = xy.mean(axis=0), xy.std(axis=0, ddof=1)
    assert f"| ours | 40 | {mx:+.2f}, {my:+.2f} | {sx:.2f}, {sy:.2f} |" in text
    fig = plot_touchdowns(found)
    assert fig.axes[0].get_title() == "ours (40)"
    # AND without a measured touchdown there is no such section
    assert "## Where the touchdowns fell" not in summary_markdown(rows[-1:], _plan())
