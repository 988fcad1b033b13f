"""The evaluation's numbers: per-strategy rates with exact intervals, costs against the omniscient
floor, the tests of the declared probability, and the files that show them.

:func:`summarise` turns rows (:data:`COLUMNS`) into one :class:`StrategySummary` per strategy;
:func:`honesty` tests each strategy's declared probabilities over all its declarations
(:func:`~landsite.experiments.stats.declared_risk_test`, :func:`~landsite.experiments.stats.spiegelhalter`);
:func:`reliability` bins the declared score against the observed truly-safe frequency of the
touchdowns, for the picture; :func:`write_summary` writes ``results.parquet``, ``summary.md`` and the
plots (``time_to_land.png``, ``reliability.png``, ``outcomes.png``, ``failures.png``,
``touchdowns.png``); :mod:`landsite.experiments.touchdown` measures where the touchdowns fell.

The outcomes are shares of all missions of a strategy; the unsafe-touchdown and false-accept rates
are over the sites it declared (what a user of its declarations meets), each with its one-sided 95%
Clopper-Pearson upper bound (:func:`~landsite.experiments.stats.clopper_pearson_upper`); times, paths
and distances are over its landed missions (a mission that never touched down has no time to
touchdown).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from landsite.experiments.stats import (
    RiskTest,
    Spiegelhalter,
    clopper_pearson,
    clopper_pearson_upper,
    declared_risk_test,
    spiegelhalter,
)
from landsite.experiments.touchdown import spread_lines, spreads

#: Columns of ``results.parquet``: name -> (Arrow type name, description).
COLUMNS: dict[str, tuple[str, str]] = {
    "strategy": ("string", "strategy flown"),
    "seed": ("int64", "city and mission seed"),
    "sensor": ("string", "what the flight computer sensed with: bisenet, oracle, depth or truth"),
    "belief": ("string", "belief model of a descent strategy (gbd, binomial), else null"),
    "outcome": ("string", "landed, no_site, aborted, collision or error"),
    "touchdown_safe": ("bool", "the true touchdown footprint was truly safe (null: no touchdown)"),
    "site_truly_safe": ("bool", "every cell of the declared site was truly safe when declared"),
    "site_cells_safe": ("int64", "cells of the declared site truly safe when it was declared"),
    "site_cells_safe_touchdown": ("int64", "cells of the declared site truly safe at touchdown"),
    "site_cells": ("int64", "cells of the declared site judged (k x k; 1 for a planner's own patch, "
                   "judged whole)"),
    "declared_score": ("double", "the number declared with the site (null: none declared)"),
    "declared_footprint_p": ("double", "P(touchdown footprint safe) of the declared site (null: none)"),
    "declared_clear_p": ("double", "P(site clear), every cell truly safe at the touchdown, of the "
                         "declared site (null: none)"),
    "declared_time_s": ("double", "flight time at which the landed site was declared (s)"),
    "flight_time_s": ("double", "flight time of the mission (s): to touchdown when landed"),
    "waited_s": ("double", "of the flight time, the seconds the drone hovered waiting for its flight "
                 "computer (flight.processing_latency_s; null: none charged)"),
    "path_m": ("double", "length of the path flown (m)"),
    "energy_j": ("double", "electrical energy spent (J)"),
    "frames": ("int64", "images captured"),
    "distance_to_destination_m": ("double", "true touchdown point to the destination (m)"),
    "touchdown_error_m": ("double", "commanded to true touchdown point (m): the navigation error"),
    "touchdown_offset_x_m": ("double", "true touchdown point minus the true ground aimed at, as the last "
                             "view before the declaration saw it, x (m; landsite.experiments.touchdown)"),
    "touchdown_offset_y_m": ("double", "the same, y (m)"),
    "omniscient_time_s": ("double", "flight time of the omniscient floor on the same seed (s)"),
    "compute_s": ("double", "compute of the flight computer (s), all stages"),
    "wall_s": ("double", "seconds to build, fly and judge the mission"),
    "failed": ("string", "truth tests the touchdown failed, comma-separated"),
    "site_failed": ("string", "truth tests some cell of the declared site failed when it was declared, "
                    "comma-separated"),
    "hazards": ("string", "transient hazards on the touchdown footprint (vehicle, street_furniture, "
                "person), comma-separated"),
    "site_hazards": ("string", "transient hazards on some cell of the declared site when it was "
                     "declared, comma-separated"),
    "error": ("string", "what went wrong (a collision, or the exception of an error row)"),
    "config_digest": ("string", "digest of the configuration flown"),
    "weights_sha256": ("string", "SHA-256 of the BiSeNet weights flown (null: none)"),
}
#: Columns that measure this machine, not the mission: they differ between runs.
TIMING_COLUMNS = ("compute_s", "wall_s")
#: Mission outcomes in the order the tables and plots show them.
OUTCOMES = ("landed_safe", "landed_unsafe", "no_site", "aborted", "collision", "error")


def outcome_class(row: dict) -> str:
    """One of :data:`OUTCOMES` for a row: a landing is split by the truth at its touchdown."""
    if row["outcome"] == "landed":
        return "landed_safe" if row["touchdown_safe"] else "landed_unsafe"
    return row["outcome"]


def _median(values) -> float:
    v = [x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.median(v)) if v else math.nan


def _quantile(values, q: float) -> float:
    v = [x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.quantile(v, q)) if v else math.nan


@dataclass(frozen=True)
class StrategySummary:
    """The numbers of one strategy over its missions (see the module docstring)."""

    strategy: str
    sensor: str
    missions: int
    counts: dict[str, int]
    declared: int
    false_accepts: int
    time_median_s: float
    time_p90_s: float
    unwaited_median_s: float
    waited_median_s: float
    ratio_median: float
    ratio_p90: float
    path_median_m: float
    distance_median_m: float
    frames_median: float
    compute_per_frame_s: float
    seeds: dict[str, list[int]] = field(default_factory=dict)

    def rate(self, outcome: str) -> float:
        """Share of the missions with ``outcome`` (one of :data:`OUTCOMES`)."""
        return self.counts[outcome] / self.missions if self.missions else math.nan

    @property
    def unsafe_rate(self) -> float:
        """Share of the declared sites whose touchdown was unsafe."""
        return self.counts["landed_unsafe"] / self.declared if self.declared else math.nan

    @property
    def unsafe_upper95(self) -> float:
        """One-sided 95% upper bound on the unsafe-touchdown rate over the declared sites."""
        return clopper_pearson_upper(self.counts["landed_unsafe"], self.declared)

    @property
    def false_accept_rate(self) -> float:
        """Share of the declared sites that were not wholly safe when declared."""
        return self.false_accepts / self.declared if self.declared else math.nan

    @property
    def false_accept_upper95(self) -> float:
        """One-sided 95% upper bound on the false-accept rate."""
        return clopper_pearson_upper(self.false_accepts, self.declared)


def summarise(rows: list[dict]) -> list[StrategySummary]:
    """One summary per strategy, in the order the strategies first appear in ``rows``."""
    out = []
    for strategy in dict.fromkeys(r["strategy"] for r in rows):
        mine = [r for r in rows if r["strategy"] == strategy]
        classes = [outcome_class(r) for r in mine]
        counts = {c: classes.count(c) for c in OUTCOMES}
        landed = [r for r in mine if r["outcome"] == "landed"]
        declared = [r for r in mine if r["site_truly_safe"] is not None]
        ratios = [r["flight_time_s"] / r["omniscient_time_s"] for r in landed if r["omniscient_time_s"]]
        frames = sum(r["frames"] or 0 for r in mine)
        compute = sum(r["compute_s"] or 0.0 for r in mine)
        seeds = {c: [r["seed"] for r, k in zip(mine, classes, strict=True) if k == c]
                 for c in ("landed_unsafe", "no_site", "aborted", "collision", "error")}
        seeds["false_accept"] = [r["seed"] for r in declared if not r["site_truly_safe"]]
        sensors = sorted({str(r["sensor"]) for r in mine})
        out.append(StrategySummary(
            strategy=strategy, sensor=",".join(sensors), missions=len(mine), counts=counts,
            declared=len(declared), false_accepts=len(seeds["false_accept"]),
            time_median_s=_median(r["flight_time_s"] for r in landed),
            time_p90_s=_quantile([r["flight_time_s"] for r in landed], 0.9),
            unwaited_median_s=_median(r["flight_time_s"] - (r.get("waited_s") or 0.0) for r in landed),
            waited_median_s=_median(r.get("waited_s") or 0.0 for r in landed),
            ratio_median=_median(ratios), ratio_p90=_quantile(ratios, 0.9),
            path_median_m=_median(r["path_m"] for r in landed),
            distance_median_m=_median(r["distance_to_destination_m"] for r in landed),
            frames_median=_median(r["frames"] for r in mine),
            compute_per_frame_s=compute / frames if frames else math.nan,
            seeds=seeds,
        ))
    return out


@dataclass(frozen=True)
class ReliabilityBin:
    """Declared scores in [lo, hi): their mean, and how often the touchdown was truly safe."""

    lo: float
    hi: float
    n: int
    mean_declared: float
    safe: int

    @property
    def observed(self) -> float:
        """Observed truly-safe frequency of the touchdowns in the bin."""
        return self.safe / self.n if self.n else math.nan

    @property
    def interval(self) -> tuple[float, float]:
        """Two-sided 95% Clopper-Pearson interval of :attr:`observed`."""
        return clopper_pearson(self.safe, self.n)


#: The probabilities a descent declares, by name: the row's column and what its failure is.
NUMBERS = {
    "P(touchdown footprint safe)": ("declared_footprint_p", lambda r: None if r["touchdown_safe"] is None
                                    else not r["touchdown_safe"]),
    "P(site clear)": ("declared_clear_p", lambda r: None if r["site_cells_safe_touchdown"] is None
                      else r["site_cells_safe_touchdown"] != r["site_cells"]),
}


def declarations(rows: list[dict], strategy: str, number: str = "P(touchdown footprint safe)"
                 ) -> tuple[np.ndarray, np.ndarray]:
    """A strategy's declarations that touched down and were judged: the declared risks of ``number``
    (one of :data:`NUMBERS`: 1 - that probability) (n,) and whether what it promised failed (n,) bool
    (the touchdown footprint unsafe; a cell of the site not truly safe at the touchdown)."""
    column, failed = NUMBERS[number]
    pts = [(1.0 - float(r[column]), failed(r)) for r in rows
           if r["strategy"] == strategy and r.get(column) is not None and failed(r) is not None]
    return np.array([p for p, _ in pts], dtype=np.float64), np.array([u for _, u in pts], dtype=bool)


def honesty(rows: list[dict]) -> dict[tuple[str, str], tuple[RiskTest, Spiegelhalter]]:
    """Per strategy that declares probabilities and per probability of :data:`NUMBERS`, the two
    tests of it over all its declarations (:func:`declarations`): one-sided, that they were no
    riskier than declared; two-sided, that the declared risks are calibrated (see
    :mod:`landsite.experiments.stats`)."""
    out = {}
    for strategy in dict.fromkeys(r["strategy"] for r in rows):
        for number in NUMBERS:
            risks, failed = declarations(rows, strategy, number)
            if risks.size:
                out[strategy, number] = (declared_risk_test(risks, failed), spiegelhalter(risks, failed))
    return out


def reliability(rows: list[dict], bins: int = 8, min_per_bin: int = 10) -> dict[str, list[ReliabilityBin]]:
    """Per strategy, the landed missions' declared scores in equal-count bins against the observed
    truly-safe frequency of their touchdowns. Strategies that declare no score are left out; a bin
    holds at least ``min_per_bin`` missions (fewer bins when there are few)."""
    out = {}
    for strategy in dict.fromkeys(r["strategy"] for r in rows):
        pts = sorted((float(r["declared_footprint_p"]), bool(r["touchdown_safe"])) for r in rows
                     if r["strategy"] == strategy and r["outcome"] == "landed"
                     and r.get("declared_footprint_p") is not None and r["touchdown_safe"] is not None)
        if not pts:
            continue
        nb = max(1, min(bins, len(pts) // min_per_bin))
        edges = np.linspace(0, len(pts), nb + 1).round().astype(int)
        group = []
        for a, b in itertools.pairwise(edges):
            part = pts[a:b]
            lo = part[0][0]
            hi = pts[b][0] if b < len(pts) else math.nextafter(part[-1][0], math.inf)
            group.append(ReliabilityBin(lo, hi, len(part), float(np.mean([p for p, _ in part])),
                                        sum(s for _, s in part)))
        out[strategy] = group
    return out


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------


def _f(v, fmt: str = ".0f", unit: str = "") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:{fmt}}{unit}"


def _pct(k: int, n: int) -> str:
    return "-" if not n else f"{k / n:.1%} ({k})"


def summary_markdown(rows: list[dict], plan, placement: str | None = None) -> str:
    """``summary.md``: what was flown (and where: ``placement``, the words of
    :func:`landsite.experiments.montecarlo.placement`), and the tables of :func:`summarise` and
    :func:`reliability`."""
    sums = summarise(rows)
    cfg = plan.config
    seeds = plan.seeds
    lines = [
        "# Evaluation summary", "",
        f"- strategies: {', '.join(plan.strategies)}; seeds {seeds[0]}..{seeds[-1]} ({len(seeds)} per "
        f"strategy); sensor {plan.sensor} (strategies without a network: depth or truth)",
        f"- city {cfg['city']['size_m']:g} m x {cfg['city']['size_m']:g} m; configuration digest "
        f"{plan.identity()['config_digest']}",
        *([f"- flown (this run) by {placement}"] if placement else []),
        "- outcomes as shares of all missions; the unsafe-touchdown and false-accept rates over the sites "
        "declared, with their one-sided 95% Clopper-Pearson upper bounds; times, paths and distances "
        "over the landed missions", "",
        "## Outcomes", "",
        "| strategy | sensor | missions | landed safe | landed unsafe | unsafe per declared site (95% upper) "
        "| no site | aborted | collision | error |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in sums:
        c, n = s.counts, s.missions
        lines.append(f"| {s.strategy} | {s.sensor} | {n} | {_pct(c['landed_safe'], n)} | "
                     f"{_pct(c['landed_unsafe'], n)} | {_f(s.unsafe_rate, '.2%')} of {s.declared} "
                     f"({_f(s.unsafe_upper95, '.2%')}) | "
                     f"{_pct(c['no_site'], n)} | {_pct(c['aborted'], n)} | {_pct(c['collision'], n)} | "
                     f"{_pct(c['error'], n)} |")
    lines += _failure_lines(failures(rows))
    lines += ["", "## Decisions", "",
              "A false accept is a declared site not wholly safe when it was declared, even if the "
              "touchdown itself was lucky.", "",
              "| strategy | sites declared | false accepts | false-accept rate (95% upper) |",
              "|---|---:|---:|---:|"]
    for s in sums:
        lines.append(f"| {s.strategy} | {s.declared} | {s.false_accepts} | "
                     f"{_f(s.false_accept_rate, '.2%')} ({_f(s.false_accept_upper95, '.2%')}) |")
    lines += ["", "## Cost", "",
              "Flight time to touchdown, and its ratio to the omniscient floor's on the same seed; the "
              "time includes the drone's waits for its flight computer (flight.processing_latency_s "
              f"{cfg['flight']['processing_latency_s']:g} s a frame), shown apart: the median wait, "
              "and the median time less it.", "",
              "| strategy | median time | median wait | median time less the wait | p90 time | "
              "median ratio | p90 ratio | median path | median distance to destination | median frames | "
              "compute per frame |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s in sums:
        lines.append(f"| {s.strategy} | {_f(s.time_median_s, '.0f', ' s')} | "
                     f"{_f(s.waited_median_s, '.1f', ' s')} | {_f(s.unwaited_median_s, '.0f', ' s')} | "
                     f"{_f(s.time_p90_s, '.0f', ' s')} | "
                     f"{_f(s.ratio_median, '.1f', 'x')} | {_f(s.ratio_p90, '.1f', 'x')} | "
                     f"{_f(s.path_median_m, '.0f', ' m')} | {_f(s.distance_median_m, '.0f', ' m')} | "
                     f"{_f(s.frames_median, '.0f')} | {_f(s.compute_per_frame_s, '.2f', ' s')} |")
    lines += _honesty_lines(honesty(rows)) + _reliability_lines(reliability(rows))
    lines += spread_lines(spreads(rows))
    lines += _missions_to_look_at(sums, rows)
    lines += ["", "![time to land](time_to_land.png)", "![reliability](reliability.png)",
              "![outcomes](outcomes.png)", "![why the failures failed](failures.png)",
              "![where the touchdowns fell](touchdowns.png)", ""]
    return "\n".join(lines)


def failures(rows: list[dict]) -> dict[str, dict[str, dict[str, int]]]:
    """Why, by strategy: ``"touchdowns"``, the unsafe touchdowns, how many failed each truth test of
    the footprint (column ``failed``) and how many had each transient hazard on it (``hazards``);
    ``"sites"``, the declared sites that were not wholly safe when declared, how many had a cell
    failing each test (``site_failed``) and how many a hazard on a cell (``site_hazards``). Each
    entry is {``"n"``: how many, test or hazard: how many} (one may fail several tests and hold
    several hazards); strategies without any are left out."""
    from landsite.world.truth import FOOTPRINT_TESTS, HAZARDS

    out: dict[str, dict[str, dict[str, int]]] = {"touchdowns": {}, "sites": {}}
    for strategy in dict.fromkeys(r["strategy"] for r in rows):
        mine = [r for r in rows if r["strategy"] == strategy]
        unsafe = [r for r in mine if outcome_class(r) == "landed_unsafe"]
        not_clear = [r for r in mine if r["site_truly_safe"] is False]
        for kind, columns, chosen in (("touchdowns", ("failed", "hazards"), unsafe),
                                      ("sites", ("site_failed", "site_hazards"), not_clear)):
            if chosen:
                tests, hazards = ([(r.get(c) or "").split(",") for r in chosen] for c in columns)
                out[kind][strategy] = {"n": len(chosen),
                                       **{t: sum(t in f for f in tests) for t in FOOTPRINT_TESTS},
                                       **{h: sum(h in f for f in hazards) for h in HAZARDS}}
    return out


def _failure_lines(why: dict) -> list[str]:
    """summary.md's tables of why the unsafe touchdowns were unsafe and why the declared sites were
    not wholly safe (:func:`failures`; none without either)."""
    from landsite.world.truth import FOOTPRINT_TESTS, HAZARDS

    columns = (*FOOTPRINT_TESTS, *HAZARDS)
    head = " | ".join(t.replace("_", " ") for t in FOOTPRINT_TESTS) + " | " + " | ".join(
        f"on it: {h.replace('_', ' ')}" for h in HAZARDS)
    lines = []
    for kind, title, text, what in (
            ("touchdowns", "Why the unsafe touchdowns were unsafe",
             "The truth tests each unsafe touchdown's footprint failed (landable surface, no person or "
             "vehicle on it, flat, clear of obstacles within the margin, inside the area), and the "
             "small hazards on it (the label table's transients); one touchdown may fail several.",
             "unsafe touchdowns"),
            ("sites", "Why the declared sites were not wholly safe",
             "The false accepts: the truth tests some cell of each such site failed when the site was "
             "declared (the same tests, judged on the site's own cells in the drone's frame), and the "
             "small hazards on some cell; one site may fail several. failures.png shows the tests of "
             "both tables.", "sites not wholly safe")):
        if why[kind]:
            lines += ["", f"## {title}", "", text, "", f"| strategy | {what} | {head} |",
                      "|---|---:|" + "---:|" * len(columns)]
            lines += [f"| {s} | {c['n']} | " + " | ".join(str(c[t]) for t in columns) + " |"
                      for s, c in why[kind].items()]
    return lines


def _honesty_lines(tests: dict) -> list[str]:
    """summary.md's tests of the declared probability (none without declarations)."""
    if not tests:
        return []
    lines = ["", "## Is the declared probability honest?", "",
             "Over every declaration that touched down, of a strategy that declares probabilities, each "
             "of its two numbers held to its own event: P(touchdown footprint safe) fails when the "
             "touchdown footprint was unsafe, P(site clear) when a cell of the site was not truly safe "
             "at the touchdown (the declared risk is 1 - the number). Riskier than declared: the "
             "one-sided exact test that the declarations were no riskier than they said (the failures "
             "against the Poisson-binomial distribution of the declared risks; it rejects from the "
             "critical count on). Spiegelhalter: the two-sided calibration statistic Z (negative: the "
             "risks were overstated, positive: understated; p from 20,000 draws of the declared risks). "
             "Power: the "
             "chance each test rejects at 5%, with this many declarations, were every true risk 2x or 3x "
             "the declared one.", "",
             "| strategy | number | declarations | failed | mean declared risk | riskier than declared: p | "
             "critical count | power at 2x / 3x | Spiegelhalter Z | p | power at 2x / 3x |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for (strategy, number), (t, z) in tests.items():
        lines.append(f"| {strategy} | {number} | {t.declarations} | {t.unsafe} | {t.mean_risk:.4f} | "
                     f"{t.p_value:.3f}{' (rejected)' if t.rejected else ''} | {t.critical} | "
                     f"{_f(t.power[2.0], '.2f')} / {_f(t.power[3.0], '.2f')} | {_f(z.z, '.2f')} | "
                     f"{_f(z.p_value, '.3f')} | {_f(z.power[2.0], '.2f')} / {_f(z.power[3.0], '.2f')} |")
    return lines


def _reliability_lines(rel: dict) -> list[str]:
    """summary.md's reliability table (none without landed declarations): a description; the tests
    are :func:`_honesty_lines`'."""
    if not rel:
        return []
    lines = ["", "## Reliability of P(touchdown footprint safe)", "",
             "Landed missions in equal-count bins of their P(touchdown footprint safe), against how often "
             "their touchdown was truly safe (95% Clopper-Pearson interval). A bin of a few dozen landings "
             "that were all safe is consistent with any declared value near 1: the tests above, over "
             "all declarations at once, are the ones that can fail.", "",
             "| strategy | declared in | missions | mean declared | observed safe | 95% interval |",
             "|---|---|---:|---:|---:|---|"]
    for strategy, group in rel.items():
        for b in group:
            lo, hi = b.interval
            lines.append(f"| {strategy} | [{b.lo:.4f}, {b.hi:.4f}) | {b.n} | {b.mean_declared:.4f} | "
                         f"{b.observed:.4f} | [{lo:.4f}, {hi:.4f}] |")
    return lines


def _missions_to_look_at(sums: list, rows: list[dict]) -> list[str]:
    """summary.md's seeds worth replaying, by strategy and what went wrong, and the errors."""
    lines = ["", "## Missions to look at", "",
             "Each replays exactly with `landsite fly --seed N --strategy S` (and the evaluation's "
             "configuration and sensor).", ""]
    any_listed = False
    for s in sums:
        for what, seeds_ in s.seeds.items():
            if seeds_:
                any_listed = True
                more = f" and {len(seeds_) - 20} more" if len(seeds_) > 20 else ""
                lines.append(f"- {s.strategy}, {what.replace('_', ' ')}: seeds "
                             f"{', '.join(map(str, seeds_[:20]))}{more}")
    if not any_listed:
        lines.append("- none: every mission landed truly safe on a truly safe site")
    errors = [r for r in rows if r["outcome"] == "error"]
    if errors:
        lines += ["", "## Errors", ""]
        lines += [f"- {r['strategy']} seed {r['seed']}: {r['error']}" for r in errors[:20]]
    return lines


def write_parquet(path: str | Path, rows: list[dict]) -> Path:
    """Write ``rows`` as ``results.parquet`` (:data:`COLUMNS`),
    atomically."""
    from landsite.errors import require
    from landsite.files import atomic_path

    pa = require("pyarrow", "experiments")
    pq = require("pyarrow.parquet", "experiments")
    types = {"string": pa.string(), "int64": pa.int64(), "double": pa.float64(), "bool": pa.bool_()}
    schema = pa.schema([pa.field(name, types[kind]) for name, (kind, _) in COLUMNS.items()])
    columns = {name: [r.get(name) for r in rows] for name in COLUMNS}
    table = pa.Table.from_pydict(columns, schema=schema)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)
    return Path(path)


def read_parquet(path: str | Path) -> list[dict]:
    """The rows of a ``results.parquet``."""
    from landsite.errors import require

    pq = require("pyarrow.parquet", "experiments")
    return pq.read_table(path).to_pylist()


#: The files of an evaluation's summary, by name: replaced as one set (:func:`write_summary`).
SUMMARY_FILES = {"results": "results.parquet", "summary": "summary.md", "time_to_land": "time_to_land.png",
                 "reliability": "reliability.png", "outcomes": "outcomes.png", "failures": "failures.png",
                 "touchdowns": "touchdowns.png"}
EVALUATION_FILES = tuple(SUMMARY_FILES.values())


def write_summary(out: str | Path, rows: list[dict], plan, placement: str | None = None) -> dict[str, Path]:
    """Write ``results.parquet``, ``summary.md`` (:func:`summary_markdown`) and the five plots into
    ``out`` as one set (each complete before any replaces the previous one:
    :func:`landsite.files.staged_set`); return the paths."""
    from landsite.files import staged_set, write_text_atomic
    from landsite.report.evaluation import (
        plot_failures,
        plot_outcomes,
        plot_reliability,
        plot_time_to_land,
        plot_touchdowns,
    )
    from landsite.report.plots import save_figure

    out, names = Path(out), SUMMARY_FILES
    with staged_set(out, EVALUATION_FILES) as stage:
        write_parquet(stage / names["results"], rows)
        write_text_atomic(stage / names["summary"], summary_markdown(rows, plan, placement))
        save_figure(plot_time_to_land(rows), stage / names["time_to_land"])
        save_figure(plot_reliability(reliability(rows)), stage / names["reliability"])
        save_figure(plot_outcomes(summarise(rows)), stage / names["outcomes"])
        save_figure(plot_failures(failures(rows)), stage / names["failures"])
        save_figure(plot_touchdowns(spreads(rows)), stage / names["touchdowns"])
    return {key: out / name for key, name in names.items()}
