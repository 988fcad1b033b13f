"""The risk trade-off: the same missions flown at several declared risks, declaring on either
number (``landsite experiment tradeoff``; docs/calibration.md, section 4).

Each point (``mission.declare_on``, ``mission.risk``) is one evaluation of the same strategies and
seeds (:func:`landsite.experiments.montecarlo.evaluate`), in ``OUT/<declare_on>-<risk>/``. A point
whose configuration the reachability check refuses (no site can reach 1 - risk of the declared
number) is listed with the reason, not flown. The table gives, per point and strategy, what a user
trades: the median and p90 time to land against the unsafe touchdowns, the declared sites not
wholly clear at the touchdown, the false accepts (not wholly safe when declared) and the missions
that found no site. ``tradeoff.png`` draws the times and the rates against the risk.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from landsite.errors import InputError

#: The files the trade-off writes into its folder, beside one evaluation folder per point.
TRADEOFF_FILES = ("tradeoff.json", "tradeoff.md", "tradeoff.png")


def check_points(risks, declare_on) -> list[tuple[str, float]]:
    """The points (declare_on, risk) of comma-separated or listed ``risks`` in (0, 1) and
    ``declare_on`` names, every pair of the two; :class:`InputError` names a bad value."""
    from landsite.mission.plan import DECLARED

    def items(v, what: str) -> list[str]:
        out = [s.strip() for s in (v.split(",") if isinstance(v, str) else v)]
        if not out or any(not s for s in out) or len(set(out)) != len(out):
            raise InputError(f"{what} must be a comma-separated list of distinct values, got {v!r}")
        return out

    values = []
    for s in items(risks, "--risks"):
        try:
            r = float(s)
        except ValueError:
            raise InputError(f"--risks: {s!r} is not a number") from None
        if not (math.isfinite(r) and 0.0 < r < 1.0):
            raise InputError(f"--risks: each risk must be in (0, 1), got {s!r}")
        values.append(r)
    names = items(declare_on, "--declare-on")
    bad = [n for n in names if n not in DECLARED]
    if bad:
        raise InputError(f"--declare-on: {bad[0]!r} is not one of {', '.join(DECLARED)}")
    return [(d, r) for d in names for r in sorted(values)]


def point_name(declare_on: str, risk: float) -> str:
    """The folder of a point: ``footprint-0.01``."""
    return f"{declare_on}-{risk:g}"


def point_rows(rows: list[dict], summaries) -> list[dict]:
    """Per strategy but the omniscient floor, the trade-off's numbers over its missions ``rows``
    (``summaries``: :func:`landsite.experiments.summary.summarise` of them)."""
    from landsite.experiments.montecarlo import FLOOR
    from landsite.experiments.stats import clopper_pearson_upper
    from landsite.experiments.summary import NUMBERS

    not_clear = NUMBERS["P(site clear)"][1]
    out = []
    for s in summaries:
        if s.strategy == FLOOR:
            continue
        mine = [r for r in rows if r["strategy"] == s.strategy and r["site_truly_safe"] is not None]
        judged = [v for v in map(not_clear, mine) if v is not None]
        unsafe = s.counts["landed_unsafe"]
        out.append({
            "strategy": s.strategy, "missions": s.missions, "declared": s.declared, "unsafe": unsafe,
            "unsafe_upper95": clopper_pearson_upper(unsafe, s.declared) if s.declared else None,
            "not_clear": sum(judged), "clear_judged": len(judged), "false_accepts": s.false_accepts,
            "no_site": s.counts["no_site"],
            "time_median_s": None if math.isnan(s.time_median_s) else s.time_median_s,
            "time_p90_s": None if math.isnan(s.time_p90_s) else s.time_p90_s,
            "distance_median_m": None if math.isnan(s.distance_median_m) else s.distance_median_m,
        })
    return out


def tradeoff(cfg, out: str | Path, *, strategies, runs: int, seed_start: int, sensor: str, risks,
             declare_on, workers: int = 2, scheduler: str | None = None, resume: bool = False,
             progress: Callable[[str, dict], None] | None = None, overwrite: bool = False,
             threads: int | None = None) -> dict:
    """Evaluate ``strategies`` on ``runs`` seeds from ``seed_start`` at every point of
    :func:`check_points` (``risks`` x ``declare_on``) over the configuration ``cfg``; write
    :data:`TRADEOFF_FILES` into ``out`` and return the ``tradeoff.json`` document.

    ``out`` must be new or empty unless ``resume`` (points already in it continue, the others
    start) or ``overwrite``. ``progress(event, info)``: ``("point", {name, index, total, refused})``
    before each point, ``("mission", {point, done, total, row})`` as
    :func:`~landsite.experiments.montecarlo.evaluate` reports. Raises the first refusal when every
    point is refused.
    """
    from landsite.config import replace
    from landsite.errors import ConfigError
    from landsite.experiments.montecarlo import FLOOR, Plan, evaluate
    from landsite.experiments.summary import summarise
    from landsite.files import output_dir, staged_set, write_json_atomic, write_text_atomic
    from landsite.report.plots import save_figure

    points = check_points(risks, declare_on)
    out = Path(out)
    if str(out).strip() in ("", "."):
        raise InputError(f"--out must name a directory, got {str(out)!r}")
    plans, refused, first_error = {}, {}, None
    for d, r in points:
        try:
            plans[d, r] = Plan.make(strategies, runs, seed_start, sensor,
                                    replace(cfg, mission={"risk": r, "declare_on": d}))
        except ConfigError as exc:
            refused[d, r] = str(exc).splitlines()[0]
            first_error = first_error or exc
    if not plans:
        raise first_error
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {str(out)!r} is not a directory")
    if not resume and not overwrite and out.is_dir() and any(out.iterdir()):
        raise InputError(f"--out {str(out)!r} is not empty: continue it with --resume, or choose an "
                         "empty or new directory")
    report = progress or (lambda event, info: None)
    names = [point_name(d, r) for d, r in points]
    with output_dir(out, command="experiment tradeoff", owns=(*TRADEOFF_FILES, *names),
                    overwrite=overwrite) as out:
        entries, floor = [], None
        for n, ((d, r), name) in enumerate(zip(points, names, strict=True)):
            report("point", {"name": name, "index": n + 1, "total": len(points),
                             "refused": refused.get((d, r))})
            entry = {"name": name, "declare_on": d, "risk": r, "refused": refused.get((d, r)),
                     "folder": None, "strategies": []}
            if (d, r) in plans:
                folder = out / name
                outcome = evaluate(plans[d, r], folder, workers=workers, scheduler=scheduler, threads=threads,
                                   resume=resume and (folder / "evaluation.json").exists(),
                                   progress=lambda k, t, row, name=name: report(
                                       "mission", {"point": name, "done": k, "total": t, "row": row}))
                sums = summarise(outcome.rows)
                entry.update(folder=name, strategies=point_rows(outcome.rows, sums))
                if floor is None:  # the floor flies the same missions at every point
                    floor = next((x.time_median_s for x in sums if x.strategy == FLOOR
                                  and not math.isnan(x.time_median_s)), None)
            entries.append(entry)
        plan = next(iter(plans.values()))
        doc = {"experiment": "tradeoff", "strategies": [s for s in plan.strategies if s != FLOOR],
               "runs": len(plan.seeds), "seed_start": plan.seeds[0], "sensor": sensor,
               "city_size_m": cfg.city.size_m, "floor_median_s": floor, "points": entries}
        with staged_set(out, TRADEOFF_FILES) as stage:
            write_json_atomic(stage / "tradeoff.json", doc)
            write_text_atomic(stage / "tradeoff.md", tradeoff_markdown(doc))
            save_figure(plot_tradeoff(doc), stage / "tradeoff.png")
        return doc


def _share(k: int, n: int) -> str:
    return "-" if not n else f"{k} ({k / n:.1%})"


def tradeoff_markdown(doc: dict) -> str:
    """``tradeoff.md``: one row per point and strategy of a :func:`tradeoff` document."""
    seeds = f"{doc['seed_start']}..{doc['seed_start'] + doc['runs'] - 1}"
    floor = doc["floor_median_s"]
    lines = [
        "# The risk trade-off", "",
        f"- strategies {', '.join(doc['strategies'])}; {doc['runs']} missions each per point "
        f"(seeds {seeds}); "
        f"sensor {doc['sensor']}; city {doc['city_size_m']:g} m",
        "- each point flies the same missions with `mission.declare_on` and `mission.risk` set; "
        "the omniscient floor's median time " + ("-" if floor is None else f"{floor:.0f} s"),
        "- unsafe: touchdowns not truly safe, over the declarations (one-sided 95% upper bound); not "
        "clear: declared sites with a cell not truly safe at the touchdown; false accepts: not wholly "
        "safe when declared", "",
        "| declared on | risk | strategy | declarations | unsafe (95% upper) | not clear at touchdown "
        "| false accepts | no site | median time | p90 time | median distance |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for p in doc["points"]:
        if p["refused"]:
            lines.append(f"| {p['declare_on']} | {p['risk']:g} | refused: {p['refused']} |" + " |" * 8)
            continue
        for s in p["strategies"]:
            up = "-" if s["unsafe_upper95"] is None else f"{s['unsafe_upper95']:.1%}"
            lines.append(
                f"| {p['declare_on']} | {p['risk']:g} | {s['strategy']} | {s['declared']} | "
                f"{s['unsafe']} ({up}) | {_share(s['not_clear'], s['clear_judged'])} | "
                f"{_share(s['false_accepts'], s['declared'])} | "
                f"{_share(s['no_site'], s['missions'])} | "
                + " | ".join("-" if s[k] is None else f"{s[k]:.0f} {u}" for k, u in
                             (("time_median_s", "s"), ("time_p90_s", "s"), ("distance_median_m", "m")))
                + " |")
    return "\n".join(lines) + "\n\n![trade-off](tradeoff.png)\n"


def plot_tradeoff(doc: dict):
    """Median (solid) and p90 (dashed) time to land, and the unsafe and not-clear shares of the
    declarations, against the declared risk: one line per declared number and strategy."""
    from landsite.report.plots import new_figure

    fig = new_figure((11.0, 4.4))
    t_ax, r_ax = fig.subplots(1, 2)
    lines: dict[tuple[str, str], list] = {}
    for p in doc["points"]:
        for s in p["strategies"]:
            lines.setdefault((p["declare_on"], s["strategy"]), []).append((p["risk"], s))
    for n, ((d, strategy), pts) in enumerate(sorted(lines.items())):
        c, label = f"C{n}", f"{strategy}, declared on {d}"
        risk = [r for r, _ in pts]
        for key, style in (("time_median_s", "o-"), ("time_p90_s", "s--")):
            t_ax.plot(risk, [math.nan if s[key] is None else s[key] for _, s in pts], style, color=c,
                      label=f"{label} ({'median' if 'median' in key else 'p90'})")
        r_ax.plot(risk, [s["unsafe"] / s["declared"] if s["declared"] else math.nan for _, s in pts], "o-",
                  color=c, label=f"{label}: unsafe")
        r_ax.plot(risk, [s["not_clear"] / s["clear_judged"] if s["clear_judged"] else math.nan
                         for _, s in pts],
                  "s--", color=c, label=f"{label}: not clear at touchdown")
    if doc["floor_median_s"] is not None:
        t_ax.axhline(doc["floor_median_s"], color="0.5", lw=1, label="omniscient floor (median)")
    risks = sorted({p["risk"] for p in doc["points"]})
    r_ax.plot(risks, risks, ":", color="0.4", label="the declared risk")
    for ax, ylabel, title in ((t_ax, "time to land (s)", "Time to land"),
                              (r_ax, "share of the declarations", "What the declarations missed")):
        ax.set_xscale("log")
        ax.set_xlabel("declared risk (mission.risk)")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="x-small")
    return fig
