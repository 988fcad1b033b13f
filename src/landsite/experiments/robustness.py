"""Robustness tables: the evaluation once per variant of the world, the prior map and the navigation
(``landsite experiment robustness``).

Every variant changes the configuration the user gave (:func:`variant_config`), and the Monte Carlo
evaluation (:func:`landsite.experiments.montecarlo.evaluate`) flies the same strategies on the same
seeds under it, into ``OUT/<variant>/`` (a folder ``landsite evaluate --resume`` could continue).
:func:`robustness` then writes ``OUT/robustness.md`` and ``OUT/robustness.json``: one row per
(variant, strategy) with the outcome rates, the false-accept rate, the median time to land and the
prior map's agreement with the truth (:func:`landsite.world.prior_map.prior_agreement`, measured on
the cities of the first seeds). A variant whose configuration is the baseline's (``stale-0.03`` under
the default ``city.stale_share``) is not flown twice: its row is the earlier variant's, marked so.
A variant whose configuration is refused (:func:`plan_variants`) gets a row that says why.

====================  ==============================================================================
``baseline``          the configuration as given
``stale-0.03``        ``city.stale_share`` 0.03 (3% of the map's pavement cells hold a hazard it lacks)
``stale-0.15``        ``city.stale_share`` 0.15
``stale-0.30``        ``city.stale_share`` 0.30
``misregistered-2m``  the prior map 2 m east of the truth (``prior_map.offset_x_m``)
``generalised``       the prior map without open-ground features under 3 m wide or 400 m^2
                      (``prior_map.generalise_width_m``, ``generalise_area_m2``): park paths, planted
                      edges of parking lots, pond shores, fountains and pools
``nav-noise-x2``      ``flight.gnss_sigma``, ``gnss_sigma_vertical`` and ``attitude_sigma_deg`` doubled;
                      ``mission.clearance_margin`` raised to the 2 sigma the configuration requires
``pedestrians-x3``    three times ``city.people_per_1000m2``
====================  ==============================================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from landsite.errors import InputError

#: The files of a robustness folder besides its variants' evaluations, replaced as one set.
ROBUSTNESS_FILES = ("robustness.json", "robustness.md")
#: The variants, in the order the table shows them: name -> one line.
VARIANTS: dict[str, str] = {
    "baseline": "the configuration as given",
    "stale-0.03": "staler prior map: city.stale_share 0.03",
    "stale-0.15": "staler prior map: city.stale_share 0.15",
    "stale-0.30": "staler prior map: city.stale_share 0.30",
    "misregistered-2m": "prior map misregistered by 2 m (east)",
    "generalised": "prior map generalised: open-ground features under 3 m wide or 400 m^2 absorbed",
    "nav-noise-x2": "navigation noise doubled (GNSS, vertical, attitude)",
    "pedestrians-x3": "three times the pedestrians",
    "small-hazards": "the small hazards the descent exists for, more of them: three times the benches, "
                     "bins, phone booths and pedestrians, and benches, bins and phone booths standing "
                     "free on the plazas (2 per 1000 m^2)",
    "stereo-depth": "depth as a stereo camera gives it (depth.model stereo: range error 1 m at 100 m "
                    "growing with the range squared, no return from water nor from half the "
                    "low-texture pixels, flying pixels at depth steps, 200 m range)",
}
#: Misregistration of the ``misregistered`` variant (m, east).
MISREGISTRATION_M = 2.0
#: Generalisation of the ``generalised`` variant: narrowest (m) and smallest (m^2) feature kept.
GENERALISE_WIDTH_M, GENERALISE_AREA_M2 = 3.0, 400.0
#: Benches, bins and phone booths standing free per 1000 m^2 of plaza in the ``small-hazards`` variant.
SMALL_HAZARDS_PLAZA = 2.0
#: Cities (the first seeds) on which each variant's prior agreement is measured.
AGREEMENT_SEEDS = 5


def check_variants(names) -> list[str]:
    """Variant names (a comma-separated string or a sequence; None: all), checked, in table order."""
    if names is None:
        return list(VARIANTS)
    items = [n.strip() for n in (names.split(",") if isinstance(names, str) else names)]
    if not items or any(not n for n in items):
        raise InputError(f"--variants must name at least one variant, got {names!r}")
    bad = [n for n in items if n not in VARIANTS]
    if bad:
        raise InputError(f"unknown variant {bad[0]!r}: use some of {', '.join(VARIANTS)}")
    return [n for n in VARIANTS if n in items]


def variant_config(name: str, cfg):
    """The configuration of variant ``name`` from ``cfg``, and notes on what had to change with it.

    Raises :class:`InputError` for an unknown name, :class:`ConfigError` when the variant's
    configuration is refused.
    """
    from landsite.config import replace, required_clearance_margin

    check_variants([name])
    notes: list[str] = []
    if name == "baseline":
        return cfg, notes
    if name.startswith("stale-"):
        return replace(cfg, city={"stale_share": float(name.split("-", 1)[1])}), notes
    if name == "misregistered-2m":
        return replace(cfg, prior_map={"offset_x_m": cfg.prior_map.offset_x_m + MISREGISTRATION_M}), notes
    if name == "generalised":
        return replace(cfg, prior_map={"generalise_width_m": GENERALISE_WIDTH_M,
                                       "generalise_area_m2": GENERALISE_AREA_M2}), notes
    if name == "pedestrians-x3":
        return replace(cfg, city={"people_per_1000m2": 3.0 * cfg.city.people_per_1000m2}), notes
    if name == "small-hazards":
        c = cfg.city
        return replace(cfg, city={"furniture_per_100m": 3.0 * c.furniture_per_100m,
                                  "phone_booths_per_km2": 3.0 * c.phone_booths_per_km2,
                                  "people_per_1000m2": 3.0 * c.people_per_1000m2,
                                  "plaza_furniture_per_1000m2": max(c.plaza_furniture_per_1000m2,
                                                                    SMALL_HAZARDS_PLAZA)}), notes
    if name == "stereo-depth":
        if cfg.depth.model == "stereo":
            notes.append("depth.model is already stereo: the variant is the configuration as given")
        return replace(cfg, depth={"model": "stereo"}), notes
    fl = cfg.flight
    flight = {"gnss_sigma": 2.0 * fl.gnss_sigma, "gnss_sigma_vertical": 2.0 * fl.gnss_sigma_vertical,
              "attitude_sigma_deg": 2.0 * fl.attitude_sigma_deg}
    if not fl.navigation_noise:
        notes.append("flight.navigation_noise is off: doubling the noise changes nothing")
    need = required_clearance_margin(fl.model_copy(update=flight), cfg.mission)
    margin = cfg.mission.clearance_margin
    if margin < need:
        raised = math.ceil(need * 100.0) / 100.0
        notes.append(f"mission.clearance_margin raised from {margin:g} m to {raised:g} m (2 sigma of "
                     "the ground-projection error at the confirm level)")
        return replace(cfg, flight=flight, mission={"clearance_margin": raised}), notes
    return replace(cfg, flight=flight), notes


def _nan_none(v):
    return None if isinstance(v, float) and math.isnan(v) else v


def summary_rows(summaries, agreement: float | None) -> list[dict]:
    """Plain rows of the table from :func:`landsite.experiments.summary.summarise` output."""
    out = []
    for s in summaries:
        out.append({
            "strategy": s.strategy, "missions": s.missions, "counts": dict(s.counts),
            "landed_safe": _nan_none(s.rate("landed_safe")),
            "landed_unsafe": _nan_none(s.rate("landed_unsafe")),
            "unsafe_rate": _nan_none(s.unsafe_rate), "unsafe_upper95": _nan_none(s.unsafe_upper95),
            "no_site": _nan_none(s.rate("no_site")),
            "declared": s.declared, "false_accepts": s.false_accepts,
            "false_accept_rate": _nan_none(s.false_accept_rate),
            "false_accept_upper95": _nan_none(s.false_accept_upper95),
            "time_median_s": _nan_none(s.time_median_s), "prior_agreement": agreement,
        })
    return out


def robustness(cfg, out: str | Path, *, strategies, runs: int, seed_start: int, sensor: str,
               variants=None, workers: int = 2, scheduler: str | None = None, resume: bool = False,
               progress: Callable[[str, dict], None] | None = None, overwrite: bool = False,
               threads: int | None = None) -> dict:
    """Evaluate ``strategies`` on ``runs`` seeds from ``seed_start`` under every variant; write the table.

    Parameters
    ----------
    cfg : Config
        The baseline configuration.
    out : path
        The robustness folder: new or empty, unless ``resume``.
    strategies, runs, seed_start, sensor
        As for :meth:`landsite.experiments.montecarlo.Plan.make` (the omniscient floor is added).
    variants : str or sequence of str, optional
        Names of :data:`VARIANTS` (default: all).
    workers, scheduler, threads : see :func:`~landsite.experiments.montecarlo.evaluate`.
    resume : bool
        Continue: variants already in ``out`` are resumed, the others started.
    progress : callable(event, info), optional
        ``("variant", {name, index, total, same_as, refused})`` before each variant, ``("mission", {variant,
        done, total, row})`` as :func:`evaluate` reports, ``("agreement", {variant, seed})`` per city
        measured.
    overwrite : bool
        Write into an ``out`` that another command wrote, or that is not empty
        (:func:`landsite.files.output_dir`).

    Returns
    -------
    dict
        The ``robustness.json`` document (see :func:`robustness_markdown` for the table).
    """
    from landsite.files import output_dir, staged_set, write_json_atomic, write_text_atomic

    names = check_variants(variants)
    out = Path(out)
    if str(out).strip() in ("", "."):
        raise InputError(f"--out must name a directory, got {str(out)!r}")
    plans, notes, refused = plan_variants(cfg, names, strategies, runs, seed_start, sensor)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {str(out)!r} is not a directory")
    if not resume and not overwrite and out.is_dir() and any(out.iterdir()):
        raise InputError(f"--out {str(out)!r} is not empty: continue it with --resume, or choose an "
                         "empty or new directory")
    with output_dir(out, command="experiment robustness", owns=(*ROBUSTNESS_FILES, *VARIANTS),
                    overwrite=overwrite) as out:  # one writer of the robustness folder
        report = progress or (lambda event, info: None)
        entries = _fly_variants(names, plans, notes, refused, out, report, workers=workers,
                                scheduler=scheduler, threads=threads, resume=resume)
        any_plan = next(iter(plans.values()))
        doc = {"experiment": "robustness", "strategies": list(any_plan.strategies),
               "runs": len(any_plan.seeds), "seed_start": any_plan.seeds[0], "sensor": sensor,
               "city_size_m": cfg.city.size_m, "variants": entries}
        with staged_set(out, ROBUSTNESS_FILES) as stage:
            write_json_atomic(stage / "robustness.json", doc)
            write_text_atomic(stage / "robustness.md", robustness_markdown(doc))
        return doc



def _fly_variants(names: list[str], plans: dict, notes: dict, refused: dict, out: Path, report, *,
                  workers: int, scheduler: str | None, threads: int | None, resume: bool) -> list[dict]:
    """Evaluate each variant into its folder of ``out`` (a variant of the same configuration as an
    earlier one shares its folder; a refused one is listed with why); robustness.json's entries."""
    from landsite.experiments.montecarlo import evaluate
    from landsite.experiments.summary import summarise

    first: dict[str, str] = {}
    done: dict[str, dict] = {}
    entries = []
    for k, name in enumerate(names):
        if name in refused:
            report("variant", {"name": name, "index": k + 1, "total": len(names), "same_as": None,
                               "refused": refused[name]})
            entries.append({"name": name, "summary": VARIANTS[name], "notes": notes[name],
                            "refused": refused[name], "config_digest": None, "same_as": None,
                            "folder": None, "prior_agreement": None, "strategies": []})
            continue
        plan = plans[name]
        digest = plan.identity()["config_digest"]
        same = first.setdefault(digest, name)
        report("variant", {"name": name, "index": k + 1, "total": len(names),
                           "same_as": None if same == name else same, "refused": None})
        if same == name:
            folder = out / name
            outcome = evaluate(plan, folder, workers=workers, scheduler=scheduler, threads=threads,
                               resume=resume and (folder / "evaluation.json").exists(),
                               progress=lambda d, t, row, name=name: report(
                                   "mission", {"variant": name, "done": d, "total": t, "row": row}))
            agreement = _agreement(plan, name, report)
            done[name] = {"folder": str(folder), "agreement": agreement,
                          "rows": summary_rows(summarise(outcome.rows), agreement["mean"])}
        entries.append({"name": name, "summary": VARIANTS[name], "notes": notes[name], "refused": None,
                        "config_digest": digest, "same_as": None if same == name else same,
                        "folder": done[same]["folder"], "prior_agreement": done[same]["agreement"],
                        "strategies": done[same]["rows"]})
    return entries


def plan_variants(cfg, names: list[str], strategies, runs: int, seed_start: int, sensor: str):
    """The evaluation plan of every variant, checked before anything flies.

    Returns (plans, notes, refused): variant -> :class:`~landsite.experiments.montecarlo.Plan`, ->
    notes of :func:`variant_config`, and -> the first line of the :class:`ConfigError` that refused
    the variant's configuration (doubled navigation noise raises the clearance margin, so a site has
    more cells and its best probability of a safe touchdown may fall short of 1 - ``mission.risk``:
    the reachability check that each strategy runs when the plan is made,
    :func:`landsite.mission.reachability.check_reachability`, then refuses it, and that variant is
    reported as refused, not flown). Bad input (:class:`InputError`) is raised; so is the first
    refusal when every variant is refused.
    """
    from landsite.errors import ConfigError
    from landsite.experiments.montecarlo import Plan

    plans, notes, refused, first_error = {}, {}, {}, None
    for name in names:
        try:
            vcfg, notes[name] = variant_config(name, cfg)
            plans[name] = Plan.make(strategies, runs, seed_start, sensor, vcfg)
        except ConfigError as exc:
            notes.setdefault(name, [])
            refused[name] = str(exc).splitlines()[0]
            first_error = first_error or exc
    if not plans:
        raise first_error
    return plans, notes, refused


def _agreement(plan, name: str, report) -> dict:
    """Prior agreement of a variant: mean over the cities of its first :data:`AGREEMENT_SEEDS` seeds."""
    from landsite.config import validate_config
    from landsite.world.city import load_city
    from landsite.world.prior_map import operator_prior_map, prior_agreement

    vcfg = validate_config(plan.config)
    per_seed = {}
    for seed in plan.seeds[:AGREEMENT_SEEDS]:
        report("agreement", {"variant": name, "seed": seed})
        city = load_city(seed, vcfg)
        per_seed[str(seed)] = prior_agreement(city, operator_prior_map(city, vcfg))
    return {"mean": sum(per_seed.values()) / len(per_seed), "per_seed": per_seed}


def _pct(v, fmt: str = ".1%") -> str:
    return "-" if v is None else f"{v:{fmt}}"


def robustness_markdown(doc: dict) -> str:
    """``robustness.md``: the table of a :func:`robustness` document, one row per (variant, strategy)."""
    seeds = f"{doc['seed_start']}..{doc['seed_start'] + doc['runs'] - 1}"
    lines = [
        "# Robustness of the evaluation", "",
        f"- strategies {', '.join(doc['strategies'])}; {doc['runs']} missions each (seeds {seeds}); "
        f"sensor {doc['sensor']}; city {doc['city_size_m']:g} m x {doc['city_size_m']:g} m",
        "- outcomes as shares of all missions of a strategy; the unsafe-touchdown and false-accept "
        "rates over the sites declared, the unsafe rate with its one-sided 95% Clopper-Pearson upper "
        "bound; the median time over the landed missions",
        f"- prior agreement: share of the cells whose prior label is the majority of their true labels "
        f"(transients left out), mean over the cities of the first {AGREEMENT_SEEDS} seeds at most",
        "- each variant's missions are in its folder (summary.md, results.parquet)", "",
        "| variant | strategy | missions | landed safe | unsafe per declared site (95% upper) | no site | "
        "false-accept rate | median time | prior agreement | notes |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for v in doc["variants"]:
        notes = "; ".join(([f"same configuration as {v['same_as']}: its missions"] if v["same_as"] else [])
                          + v["notes"] + ([f"refused, not flown: {v['refused']}"] if v["refused"] else []))
        if v["refused"]:
            lines.append(f"| {v['name']} | - | 0 | - | - | - | - | - | - | {notes} |")
        for r in v["strategies"]:
            fa = "-" if r["false_accept_rate"] is None else (
                f"{r['false_accept_rate']:.1%} ({r['false_accepts']}/{r['declared']})")
            t = "-" if r["time_median_s"] is None else f"{r['time_median_s']:.0f} s"
            lines.append(
                f"| {v['name']} | {r['strategy']} | {r['missions']} | {_pct(r['landed_safe'])} | "
                f"{_pct(r['unsafe_rate'])} ({_pct(r['unsafe_upper95'], '.2%')}) | {_pct(r['no_site'])} | "
                f"{fa} | {t} | {_pct(r['prior_agreement'], '.2%')} | {notes} |")
    lines += ["", "Variants:", ""] + [f"- {v['name']}: {v['summary']}" for v in doc["variants"]] + [""]
    return "\n".join(lines)
