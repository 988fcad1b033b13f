"""The subcommands of many missions: ``evaluate``, ``calibrate``, ``experiment``."""

from __future__ import annotations

import sys
import time

from landsite.app.parts import SENSORS
from landsite.cli.arguments import _hms, _int_in, _out_arguments, _path, _seed


def _add_evaluate(sub) -> None:
    from landsite.app.strategies import STRATEGIES

    p = sub.add_parser(
        "evaluate",
        help="fly every strategy on the same seeded missions (Monte Carlo, on Dask)",
        description="Fly --runs missions (seeds --seed-start ...) of each strategy with the same "
                    "simulator, sensor and evaluator, on a Dask LocalCluster of --workers processes "
                    "(or a running scheduler), and write results.parquet (one row per strategy and "
                    "seed), summary.md (rates with 95% Clopper-Pearson bounds, costs against the "
                    "omniscient floor, the reliability of the declared score) and plots into --out. "
                    "The omniscient floor is always flown beside the strategies asked for. An "
                    "interrupted evaluation continues with --resume, which may also add seeds or "
                    "strategies. Strategies: " + "; ".join(f"{s.name}: {s.summary}"
                                                            for s in STRATEGIES.values()),
    )
    _add_plan_arguments(p, "missions per strategy (seeds)")
    _out_arguments(p, "evaluation directory")
    p.add_argument("--resume", action="store_true", help="continue the evaluation in --out")

    def run(args) -> int:
        from landsite.config import load_config, replace
        from landsite.experiments.montecarlo import Plan, evaluate, placement, threads_per_worker
        from landsite.experiments.summary import outcome_class, summarise

        cfg = load_config(args.config)
        if args.city_size is not None:
            cfg = replace(cfg, city={"size_m": args.city_size})
        plan = Plan.make(args.strategies, args.runs, args.seed_start, args.sensor, cfg)
        threads = threads_per_worker(args.workers, args.threads, args.scheduler is not None)
        started = time.perf_counter()
        first = {}

        def progress(done: int, total: int, row) -> None:
            if row is None:
                first["done"] = done
                print(f"landsite evaluate: {total} missions ({', '.join(plan.strategies)} x "
                      f"{len(plan.seeds)} seeds, sensor {plan.sensor}), {done} already flown; "
                      + placement(args.workers, threads, args.scheduler),
                      file=sys.stderr, flush=True)
                return
            now = done - first["done"]
            rate = (time.perf_counter() - started) / max(now, 1)
            eta = rate * (total - done)
            what = outcome_class(row).replace("_", " ")
            print(f"  {done}/{total} {row['strategy']} seed {row['seed']}: {what}"
                  + (f", {row['flight_time_s']:.0f} s flown" if row["flight_time_s"] is not None else "")
                  + f" (ETA {_hms(eta)})",
                  file=sys.stderr, flush=True)

        result = evaluate(plan, args.out, workers=args.workers, scheduler=args.scheduler, threads=threads,
                          resume=args.resume, progress=progress, overwrite=args.overwrite)
        for s in summarise(result.rows):
            print(f"{s.strategy:<12} {s.missions:>5} missions: landed safe {s.rate('landed_safe'):.1%}, "
                  f"unsafe {s.unsafe_rate:.1%} of {s.declared} declared (95% upper "
                  f"{s.unsafe_upper95:.2%}), no site "
                  f"{s.rate('no_site'):.1%}; median time {s.time_median_s:.0f} s "
                  f"({s.ratio_median:.1f}x omniscient)")
        print(f"wrote {', '.join(str(p) for p in result.files.values())}")
        if result.errors:
            print(f"landsite evaluate: {len(result.errors)} missions raised an error (see "
                  f"{args.out / 'summary.md'}); --resume flies them again", file=sys.stderr)
            return 1
        return 0

    p.set_defaults(func=run)


def _add_plan_arguments(p, runs_help: str) -> None:
    """The arguments of an evaluation plan and where it runs (``evaluate``, ``experiment robustness``)."""
    from landsite.app.strategies import STRATEGIES

    p.add_argument("--strategies", required=True, metavar="LIST",
                   help=f"comma-separated strategies ({', '.join(STRATEGIES)})")
    p.add_argument("--runs", type=_int_in(1, 1_000_000), required=True, metavar="N", help=runs_help)
    p.add_argument("--seed-start", type=_seed, required=True, metavar="S", help="first seed")
    p.add_argument("--sensor", choices=("oracle", "bisenet"), required=True,
                   help="segmenter of the strategies that use one")
    p.add_argument("--city-size", type=float, metavar="M", help="city edge (m): city.size_m")
    p.add_argument("--config", type=_path, metavar="FILE", help="TOML file overlaid on the defaults")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_int_in(0, 1 << 20), default=2, metavar="K",
                       help="processes of the local Dask cluster (default 2; 0: no Dask, in this process)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (its workers need landsite)")
    p.add_argument("--threads", type=_int_in(1, 256), metavar="T",
                   help="threads of each worker's missions in torch, numba and BLAS (default: the cores "
                        "shared out among the workers, workers x threads = cores; 1 on a --scheduler)")


def _add_calibrate(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="measure the sensor model, the priors and the site model on calibration cities",
        description="Fly every configured level over a region of each calibration city (seeds "
                    "--seed-start ... from 50000 up, apart from mission, evaluation and training "
                    "seeds), take each cell's trial as a mission does, pair it with the cell's truth, "
                    "and fit by maximum likelihood the hit and false-alarm rates and the GBD dependence "
                    "per level and per label group (with a likelihood-ratio test against one pooled "
                    "sensor), each label's prior Pr(safe), and the site model (the probability of a "
                    "safe touchdown against the union bound over a site's cells). Writes into --out "
                    "calibration.toml (a fragment `landsite fly --config` accepts), calibration.json "
                    "(provenance: weights SHA-256, cities, counts, 95%% intervals, parameter "
                    "recovery), report.md and figures. Each city is kept in --out/cities, so an "
                    "interrupted run goes on where it stopped when started again.",
    )
    p.add_argument("--sensor", choices=SENSORS, required=True, help="the segmenter measured")
    p.add_argument("--cities", type=_int_in(2, 50_000), required=True, metavar="N",
                   help="calibration cities (>= 2)")
    p.add_argument("--seed-start", type=_seed, default=50000, metavar="S",
                   help="first calibration seed (default 50000)")
    p.add_argument("--region", type=float, default=240.0, metavar="M",
                   help="edge of the square region flown in each city (m, default 240)")
    p.add_argument("--touchdown", type=_path, metavar="RESULTS",
                   help="an evaluation's results.parquet whose measured touchdown offsets (strategy "
                        "ours) the site model integrates (default: those of the shipped calibration)")
    p.add_argument("--delay", type=float, default=None, metavar="S",
                   help="seconds from the last view to the touchdown at which the sites are judged "
                        "(default: the descent from the confirm level at the vertical speed limit)")
    p.add_argument("--config", type=_path, metavar="FILE", help="TOML file overlaid on the defaults")
    _out_arguments(p, "calibration directory")

    def run(args) -> int:
        from landsite.config import load_config
        from landsite.experiments.calibrate import measured_touchdowns, run_calibration

        cfg = load_config(args.config)
        touchdown = measured_touchdowns(args.touchdown) if args.touchdown else None
        started = time.perf_counter()

        def progress(event: str, info: dict) -> None:
            if event == "city":
                done = info["index"]
                eta = ("" if not done else
                       f" (ETA {_hms((time.perf_counter() - started) / done * (info['cities'] - done))})")
                print(f"  city {done + 1}/{info['cities']} seed {info['seed']}"
                      + (": collected before" if info["cached"] else eta), file=sys.stderr, flush=True)
            elif event == "level":
                print(f"    level {info['level']} ({info['altitude_m']:g} m): {info['captures']} captures",
                      file=sys.stderr, flush=True)
            elif event == "fit":
                print(f"  fitting {info['cities']} cities", file=sys.stderr, flush=True)

        command = (f"landsite calibrate --sensor {args.sensor} --cities {args.cities} --seed-start "
                   f"{args.seed_start} --region {args.region:g}"
                   + (f" --delay {args.delay:g}" if args.delay is not None else "")
                   + (" --touchdown RESULTS" if args.touchdown else "")
                   + (f" --config {args.config}" if args.config else "") + " --out DIR")
        files = run_calibration(cfg, args.sensor, range(args.seed_start, args.seed_start + args.cities),
                                args.out, region_m=args.region, delay_s=args.delay, touchdown=touchdown,
                                command=command, progress=progress, overwrite=args.overwrite)
        print(f"wrote {', '.join(str(f) for f in files.values())}")
        return 0

    p.set_defaults(func=run)


def _add_experiment(sub) -> None:
    from landsite.experiments.paper import DEFAULT_ALTITUDES, DEFAULT_BOOTHS, DEFAULT_SEED_START
    from landsite.experiments.robustness import VARIANTS

    p = sub.add_parser(
        "experiment",
        help="run one of the paper's experiments, the robustness tables or the risk trade-off",
        description="Run an experiment of the paper's section 4 (figure 14: altitude-trials; figures "
                    "10-11: single-altitude), the evaluation under degraded prior maps, navigation "
                    "and crowds (robustness), or the same missions at several declared risks "
                    "(tradeoff). Each writes JSON and PNG (or Markdown) into --out.",
    )
    names = p.add_subparsers(dest="experiment", metavar="NAME", required=True)
    alts = ",".join(f"{h:g}" for h in DEFAULT_ALTITUDES)

    a = names.add_parser(
        "altitude-trials",
        help="figure 14: trials of phone-booth cells observed from 10 to 200 m",
        description="Find phone booths on the sidewalks of the cities --seed-start, --seed-start + 1, "
                    "..., choose for each the cell it occupies (partly) whose other texels are all "
                    "landable, put the camera straight above it at every altitude, and take the "
                    "cell's trial as a mission does (pipeline counts, the view rule N_pc >= "
                    "n_min_fraction x expected pixels, H = 1 iff N_p / N_pc > rho), and that of a "
                    "control cell of the same ground two or three cells away, from the same frame. "
                    "Writes altitude_trials.json (altitudes, success_frequency per sensor, the "
                    "control cells' too, every raw trial: sensor, kind, seed, cell, altitude, "
                    "outcome, N_pc, N_p) and altitude_trials.png.",
    )
    _out_arguments(a, "output directory")
    a.add_argument("--sensor", choices=(*SENSORS, "both"), default="both",
                   help="segmenter(s) of the same frames (default both)")
    a.add_argument("--booths", type=_int_in(1, 10_000), default=DEFAULT_BOOTHS, metavar="N",
                   help=f"booth cells to observe (default {DEFAULT_BOOTHS}, as in the paper)")
    a.add_argument("--seed-start", type=_seed, default=DEFAULT_SEED_START, metavar="S",
                   help=f"first city seed (default {DEFAULT_SEED_START}: apart from the small seeds of "
                        "missions and the training cities of the segmenter)")
    a.add_argument("--altitudes", default=alts, metavar="LIST",
                   help="comma-separated camera altitudes in m, increasing (default 10 to 200 by 10)")
    a.add_argument("--city-size", type=float, metavar="M", help="city edge (m): city.size_m")
    a.add_argument("--navigation-noise", action="store_true",
                   help="apply the [flight] navigation error to the frames' poses (default: exact, so "
                        "that the trial is of the chosen cell)")
    a.add_argument("--config", type=_path, metavar="FILE", help="TOML file overlaid on the defaults")
    a.set_defaults(func=_run_altitude_trials)

    s = names.add_parser(
        "single-altitude",
        help="figures 10-11: prior against posterior after one level, each cell updated once",
        description="Capture nadir frames at one altitude in a lawnmower over a square around the "
                    "city centre, push them through the mission's sensing path with a one-level "
                    "ledger, close the level (each cell seen gets exactly one trial) and write "
                    "single_altitude.png (prior and posterior Pr(K > kappa), the trials) and "
                    "single_altitude.json (cells updated, successes, mean exceedance before and "
                    "after per prior label, truly safe cells among the successes and failures).",
    )
    _out_arguments(s, "output directory")
    s.add_argument("--altitude", type=float, default=100.0, metavar="H",
                   help="altitude of the level (m, in (0, 1000]; default 100)")
    s.add_argument("--seed", type=_seed, default=DEFAULT_SEED_START,
                   help=f"city and sensor-noise seed (default {DEFAULT_SEED_START})")
    s.add_argument("--sensor", choices=SENSORS, default=None,
                   help="segmenter (default: bisenet when its shipped weights exist, else oracle)")
    s.add_argument("--area", type=float, default=300.0, metavar="M",
                   help="edge of the square flown over, centred on the area (m, default 300)")
    s.add_argument("--belief", choices=("binomial", "gbd"), default="binomial",
                   help="the level's update: binomial (the paper's: the outcome added to alpha or "
                        "beta) or gbd (the sensor model of the mission level nearest the altitude)")
    s.add_argument("--city-size", type=float, metavar="M", help="city edge (m): city.size_m")
    s.add_argument("--navigation-noise", action="store_true",
                   help="apply the [flight] navigation error to the frames' poses (default: exact)")
    s.add_argument("--config", type=_path, metavar="FILE", help="TOML file overlaid on the defaults")
    s.set_defaults(func=_run_single_altitude)

    r = names.add_parser(
        "robustness",
        help="the evaluation under staler, misregistered and generalised prior maps, doubled "
             "navigation noise and three times the pedestrians",
        description="Run the Monte Carlo evaluation (as landsite evaluate) once per variant, each into "
                    "OUT/<variant>/, and write OUT/robustness.md and OUT/robustness.json: one row per "
                    "variant and strategy with landed safe, landed unsafe (95% upper bound), no site, "
                    "false-accept rate, median time and the prior map's agreement with the true "
                    "labels. Variants: " + "; ".join(f"{k}: {v}" for k, v in VARIANTS.items()),
    )
    r.add_argument("--variants", metavar="LIST", help="comma-separated variants (default: all)")
    _add_plan_arguments(r, "missions per strategy and variant")
    _out_arguments(r, "robustness directory")
    r.add_argument("--resume", action="store_true", help="continue the robustness run in --out")
    r.set_defaults(func=_run_robustness)

    t = names.add_parser(
        "tradeoff",
        help="the same missions at several declared risks, declaring on either number: time against "
             "what the declarations missed",
        description="Run the Monte Carlo evaluation (as landsite evaluate) once per point of --risks x "
                    "--declare-on (mission.risk and mission.declare_on set over the configuration), each "
                    "into OUT/<declare_on>-<risk>/, and write OUT/tradeoff.md, OUT/tradeoff.json and "
                    "OUT/tradeoff.png: per point and strategy the declarations, unsafe touchdowns (95% "
                    "upper bound), sites not clear at the touchdown, false accepts, no site, and the "
                    "median and p90 time. A point no site can reach is listed as refused, not flown.",
    )
    t.add_argument("--risks", required=True, metavar="LIST",
                   help="comma-separated declared risks in (0, 1), e.g. 0.005,0.01,0.02,0.05")
    t.add_argument("--declare-on", default="footprint", metavar="LIST",
                   help="comma-separated declared numbers: footprint, site (default footprint)")
    _add_plan_arguments(t, "missions per strategy and point")
    _out_arguments(t, "trade-off directory")
    t.add_argument("--resume", action="store_true", help="continue the trade-off in --out")
    t.set_defaults(func=_run_tradeoff)


def _experiment_config(args, navigation_noise: bool | None = None):
    """The configuration of an experiment: --config, --city-size, exact navigation unless asked."""
    from landsite.config import load_config, replace

    cfg = load_config(args.config)
    if args.city_size is not None:
        cfg = replace(cfg, city={"size_m": args.city_size})
    if navigation_noise is False:
        cfg = replace(cfg, flight={"navigation_noise": False})
    return cfg


def _run_altitude_trials(args) -> int:
    from landsite.app.parts import check_sensor_available
    from landsite.errors import InputError
    from landsite.experiments import paper
    from landsite.files import output_dir

    try:
        altitudes = [float(v) for v in str(args.altitudes).split(",")]
    except ValueError:
        raise InputError(f"--altitudes must be comma-separated numbers (m), got {args.altitudes!r}") from None
    altitudes = paper.check_camera_altitudes(altitudes)
    if isinstance(args.booths, bool) or args.booths < 1:
        raise InputError(f"--booths must be an integer >= 1, got {args.booths!r}")
    if args.seed_start < 0:
        raise InputError(f"--seed-start must be an integer >= 0, got {args.seed_start!r}")
    cfg = _experiment_config(args, args.navigation_noise)
    sensors = list(SENSORS) if args.sensor == "both" else [args.sensor]
    for s in sensors:
        check_sensor_available(s, cfg)
    with output_dir(args.out, command="experiment altitude-trials", owns=paper.ALTITUDE_TRIALS_FILES,
                    overwrite=args.overwrite) as out:
        started = time.perf_counter()
        print(f"landsite experiment altitude-trials: {args.booths} booth cells from seed "
              f"{args.seed_start}, {len(altitudes)} altitudes {altitudes[0]:g}..{altitudes[-1]:g} m, "
              f"sensors {', '.join(sensors)}",
              file=sys.stderr, flush=True)

        def progress(event: str, info: dict) -> None:
            if event == "booth":
                eta = (time.perf_counter() - started) / info["done"] * (info["total"] - info["done"])
                marks = "  ".join(f"{k} {v}" for k, v in info["outcomes"].items())
                print(f"  {info['done']}/{info['total']} seed {info['seed']} cell {tuple(info['cell'])}: "
                      f"{marks} "
                      f"(+ success, - failure, low to high; ETA {_hms(eta)})", file=sys.stderr, flush=True)
            elif event == "city":
                print(f"  city {info['seed']}: {info['booths']} phone booths, {info['observed']} observed; "
                      f"left out: {info['no_clean_cell']} with no cell of landable ground around them, "
                      f"{info['camera_blocked']} with the camera inside an object at the lowest altitude",
                      file=sys.stderr, flush=True)

        sims = paper.seeded_simulators(cfg, args.seed_start, truth_at_capture="oracle" in sensors)
        doc = paper.altitude_trials(cfg, sims, sensors, booths=args.booths, altitudes=altitudes,
                                    progress=progress)
        files = paper.write_altitude_trials(doc, out)
        print("altitude (m) " + " ".join(f"{h:>5g}" for h in doc["altitudes"]))
        for s in sensors:
            freq = doc["success_frequency"][s]
            print(f"{s:<12} " + " ".join("    -" if f is None else f"{f:5.2f}" for f in freq))
        print(f"wrote {', '.join(str(f) for f in files.values())}")
        return 0


def _run_single_altitude(args) -> int:
    from landsite.app.parts import check_sensor_available, default_sensor, make_segmenter
    from landsite.experiments import paper
    from landsite.files import output_dir
    from landsite.sim.embedded import EmbeddedSimulator

    paper.check_single_altitude(args.altitude, args.area, args.belief)
    cfg = _experiment_config(args, args.navigation_noise)
    sensor = args.sensor or default_sensor(cfg)
    check_sensor_available(sensor, cfg)
    with output_dir(args.out, command="experiment single-altitude", owns=paper.SINGLE_ALTITUDE_FILES,
                    overwrite=args.overwrite) as out:
        print(f"landsite experiment single-altitude: seed {args.seed}, {args.altitude:g} m over "
              f"{args.area:g} m x {args.area:g} m, sensor {sensor}, belief {args.belief}; building the "
              "city ...",
              file=sys.stderr, flush=True)
        sim = EmbeddedSimulator(cfg, args.seed, truth_at_capture=sensor == "oracle")

        def progress(event: str, info: dict) -> None:
            print(f"  frame {info['done']}/{info['total']} at ({info['x']:.0f}, {info['y']:.0f}) m",
                  file=sys.stderr, flush=True)

        result = paper.single_altitude(cfg, sim, make_segmenter(sensor, sim, cfg, args.seed),
                                       altitude=args.altitude, area_m=args.area, belief=args.belief,
                                       sensor=sensor, progress=progress)
        files = paper.write_single_altitude(result, out)
        st = result.stats
        print(f"{st['frames']} frames, {st['cells_updated']} cells updated once each: {st['successes']} "
              f"successes ({st['successes_truly_safe']} truly safe), {st['failures']} failures "
              f"({st['failures_truly_safe']} truly safe); mean Pr(K > {st['kappa']:g}) "
              f"{st['prior_exceedance_mean']:.3f} -> {st['posterior_exceedance_mean']:.3f}")
        for name, v in st["by_prior_label"].items():
            print(f"  {name:<14} {v['cells']:>6} cells, {v['successes']:>6} successes: "
                  f"{v['prior_exceedance_mean']:.3f} -> {v['posterior_exceedance_mean']:.3f}")
        print(f"wrote {', '.join(str(f) for f in files.values())}")
        return 0


def _mission_printer(group: str):
    """The printer of an experiment's ``("mission", info)`` progress events, each evaluation of it a
    ``group`` (``info[group]``: its variant or its point), with the rate and the group's ETA."""
    from landsite.experiments.summary import outcome_class

    started = time.perf_counter()
    count = {"flown": 0}

    def mission(info: dict) -> None:
        if info["row"] is None:
            print(f"  {info['total']} missions, {info['done']} already flown", file=sys.stderr, flush=True)
            return
        count["flown"] += 1
        row = info["row"]
        rate = (time.perf_counter() - started) / count["flown"]
        print(f"  {info[group]} {info['done']}/{info['total']} {row['strategy']} seed {row['seed']}: "
              f"{outcome_class(row).replace('_', ' ')} ({rate:.0f} s a mission so far, {group} ETA "
              f"{_hms(rate * (info['total'] - info['done']))})", file=sys.stderr, flush=True)

    return mission


def _run_robustness(args) -> int:
    from landsite.experiments.robustness import robustness

    cfg = _experiment_config(args)
    mission = _mission_printer("variant")

    def progress(event: str, info: dict) -> None:
        if event == "variant":
            same = f" (same configuration as {info['same_as']}: not flown again)" if info["same_as"] else ""
            why = f" refused, not flown: {info['refused']}" if info["refused"] else ""
            print(f"landsite experiment robustness: variant {info['index']}/{info['total']} "
                  f"{info['name']}{same}{why}", file=sys.stderr, flush=True)
        elif event == "mission":
            mission(info)
        elif event == "agreement":
            print(f"  {info['variant']}: prior agreement of city {info['seed']}", file=sys.stderr, flush=True)

    doc = robustness(cfg, args.out, strategies=args.strategies, runs=args.runs,
                     seed_start=args.seed_start, sensor=args.sensor, variants=args.variants,
                     workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                     progress=progress, overwrite=args.overwrite, threads=args.threads)
    for v in doc["variants"]:
        if v["refused"]:
            print(f"{v['name']:<17} refused: {v['refused']}")
        for r in v["strategies"]:
            print(f"{v['name']:<17} {r['strategy']:<11} landed safe {r['landed_safe']:.1%}, unsafe "
                  f"{r['landed_unsafe']:.1%}, no site {r['no_site']:.1%}; prior agreement "
                  f"{r['prior_agreement']:.2%}")
    print(f"wrote {args.out / 'robustness.md'}, {args.out / 'robustness.json'}")
    return 0


def _run_tradeoff(args) -> int:
    from landsite.experiments.tradeoff import tradeoff

    cfg = _experiment_config(args)
    mission = _mission_printer("point")

    def progress(event: str, info: dict) -> None:
        if event == "point":
            why = f" refused, not flown: {info['refused']}" if info["refused"] else ""
            print(f"landsite experiment tradeoff: point {info['index']}/{info['total']} {info['name']}{why}",
                  file=sys.stderr, flush=True)
        elif event == "mission":
            mission(info)

    doc = tradeoff(cfg, args.out, strategies=args.strategies, runs=args.runs, seed_start=args.seed_start,
                   sensor=args.sensor, risks=args.risks, declare_on=args.declare_on, workers=args.workers,
                   scheduler=args.scheduler, resume=args.resume, progress=progress,
                   overwrite=args.overwrite, threads=args.threads)
    for p in doc["points"]:
        if p["refused"]:
            print(f"{p['name']:<16} refused: {p['refused']}")
        for r in p["strategies"]:
            t = "-" if r["time_median_s"] is None else f"{r['time_median_s']:.0f} s"
            print(f"{p['name']:<16} {r['strategy']:<11} {r['declared']} declared, {r['unsafe']} unsafe, "
                  f"{r['not_clear']} not clear at the touchdown; median time {t}")
    print(f"wrote {', '.join(str(args.out / n) for n in ('tradeoff.md', 'tradeoff.json', 'tradeoff.png'))}")
    return 0
