"""The calibration, end to end: collected cities -> a fitted sensor, priors and site model -> a
configuration fragment with its provenance (``landsite calibrate``; docs/calibration.md).

:func:`fit_calibration` takes the views and sites of calibration cities
(:mod:`landsite.experiments.calibration_data`) and fits, by maximum likelihood
(:mod:`landsite.experiments.sensor_fit`):

* the sensor, per level and per prior-label group (``groups``), and pooled over the groups, with the
  likelihood-ratio test of the grouping;
* the prior Pr(safe) = pi_L of every prior label (the mission's belief grid carries it as the
  two-point Beta prior :func:`~landsite.experiments.sensor_fit.beta_prior`), and, per label, the
  beta-binomial spread of its safe share across cities (how differently outdated the map is);
* the **site models**, one per site size of
  :data:`~landsite.experiments.calibration_data.SITE_SIZES` (3 x 3 and 5 x 5 cells), cross-fitted:
  the cities are split into two folds by seed; the sensor fitted on one fold gives every site of the
  other its union bound U over its cells' posteriors. Two maps of U are measured:
  g, P(touchdown footprint safe), from the truth of touchdowns around the site's centre on the
  :data:`~landsite.experiments.calibration_data.TOUCHDOWN_OFFSETS` lattice weighted by the measured
  touchdown error (:class:`~landsite.experiments.touchdown.TouchdownModel`; beyond the lattice
  counts unsafe); and P(site clear), every cell of the site truly safe, both judged a touchdown
  delay after the last view. Over bins of U that hold at least :data:`MIN_SITES` sites, each bin's
  lower bound is the smaller of its one-sided 95% Clopper-Pearson bound and its city-cluster
  bootstrap's 5% quantile, and the knot at the bin is the least lower bound of that bin and those
  above it (:func:`site_knots`): a map never decreases and never promises more than any bin's own
  data show.

A parameter-recovery run (:func:`recovery`) draws histories from the fitted values and fits them
again. :meth:`Calibration.fragment` is the TOML that ``landsite fly --config`` accepts;
:meth:`Calibration.provenance` the JSON record of where it came from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from landsite.errors import InputError
from landsite.experiments.calibration_data import (
    GROUPS,
    SITE_LABELS,
    SiteTable,
    ViewTable,
)
from landsite.experiments.sensor_fit import (
    PRIOR_CONCENTRATION,
    Histories,
    SensorFit,
    beta_prior,
    fit_priors,
    fit_sensor,
    likelihood_ratio_test,
    simulate,
)
from landsite.experiments.touchdown import TouchdownModel
from landsite.labels import BY_ID, BY_NAME, LABELS

#: Fewest sites (by weight) a bin of U needs to give a knot of the site model.
MIN_SITES = 200
#: City-cluster bootstrap draws behind each bin's lower bound (:func:`site_knots`).
BOOTSTRAP_RESAMPLES = 400
#: Edges of the bins of U whose safe frequencies become the site model's knots.
U_EDGES = (-math.inf, -2.0, -1.0, -0.5, 0.0, 0.25, 0.5, 0.65, 0.75, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97,
           0.98, 0.99, 1.0)


@dataclass
class SiteBin:
    """One bin of U: its range, mean U, the sites in it (by weight) and their safe frequency."""

    lo: float
    hi: float
    mean_u: float
    sites: float
    safe: float
    lower: float
    upper: float

    @property
    def frequency(self) -> float:
        """Observed frequency of a safe touchdown."""
        return self.safe / self.sites


@dataclass
class SiteFit:
    """The site model of one site size: the bins of U and knots of P(touchdown footprint safe) (g)
    and of P(site clear), for sites of ``k`` x ``k`` cells; and the bins of the same sites scored on
    their survey and confirm trials alone (``direct_bins``: sites the descent takes straight to their
    confirm view), the check that g holds for them too."""

    k: int
    bins: list[SiteBin]
    knots: list[list[float]]
    clear_bins: list[SiteBin]
    clear_knots: list[list[float]]
    direct_bins: list[SiteBin]

    def as_dict(self) -> dict:
        """Plain JSON-able data (the provenance's ``site_model.sizes[k]``)."""
        return {"k": self.k, "knots": self.knots, "bins": [b.__dict__.copy() for b in self.bins],
                "direct": {"bins": [b.__dict__.copy() for b in self.direct_bins]},
                "clear": {"knots": self.clear_knots, "bins": [b.__dict__.copy() for b in self.clear_bins]}}


@dataclass
class Calibration:
    """A fitted calibration (see the module docstring)."""

    sensor: str
    seeds: tuple[int, ...]
    altitudes: tuple[float, ...]
    grouped: SensorFit
    pooled: SensorFit
    lr_test: tuple[float, int, float]
    prior_safe: dict[str, float]
    prior_cells: dict[str, tuple[int, int]]
    prior_safe_ci: dict[str, tuple[float, float]]
    city_spread: dict[str, tuple[float, float]]
    sites: dict[int, SiteFit]
    touchdown: TouchdownModel
    left_out_cells: int
    budgets_s: tuple[float, ...] = ()
    weights_sha256: str | None = None
    recovery: dict = field(default_factory=dict)

    def fragment(self, command: str) -> str:
        """The configuration fragment (TOML) ``landsite fly --config`` accepts."""
        g = self.grouped
        p = self.pooled

        def arr(v) -> str:
            return "[" + ", ".join(f"{float(x):.6g}" for x in v) + "]"

        def knots(table) -> str:
            return "[" + ", ".join(f"[{u:.6g}, {q:.6g}]" for u, q in table) + "]"

        theta0 = lambda t: [0.0, *list(t[1:])]  # noqa: E731 - the first level has no trial before it
        budgets = self.budgets_s[:1] if len(set(self.budgets_s)) == 1 else self.budgets_s  # one for all
        lines = [f"# {command}", "# Calibration of the sensor; provenance in the JSON file beside this one.",
                 "", "[mission]", f"levels = {arr(self.altitudes)}",
                 *([f"level_budget_s = {arr(budgets)}"] if budgets else []),
                 "", "[mission.site_calibration]",
                 *(f"{k} = {knots(f.knots)}" for k, f in sorted(self.sites.items())),
                 "", "[mission.clear_calibration]",
                 *(f"{k} = {knots(f.clear_knots)}" for k, f in sorted(self.sites.items())),
                 "", "[sensing]", f"theta = {arr(theta0(p.theta['all']))}", f"hit = {arr(p.hit['all'])}",
                 f"false_alarm = {arr(p.false_alarm['all'])}"]
        for name, members in g.groups.items():
            labels = ", ".join(f'"{m}"' for m in members)
            lines += ["", f"[sensing.groups.{name}]", f"labels = [{labels}]",
                      f"theta = {arr(theta0(g.theta[name]))}", f"hit = {arr(g.hit[name])}",
                      f"false_alarm = {arr(g.false_alarm[name])}"]
        lines += ["", "[prior.table]"]
        for lab in LABELS:
            if lab.name in self.prior_safe:
                a, b = beta_prior(self.prior_safe[lab.name])
                lines.append(f"{lab.name} = [{a:.6g}, {b:.6g}]")
        return "\n".join(lines) + "\n"

    def provenance(self, command: str) -> dict:
        """Where the fragment came from: sensor, weights, cities, counts, intervals, tests."""
        g, p = self.grouped, self.pooled

        def sensor(fit: SensorFit, name: str) -> dict:
            return {"labels": list(fit.groups[name]),
                    **{k: np.asarray(getattr(fit, k)[name]).tolist()
                       for k in ("hit", "false_alarm", "theta")},
                    **{f"{k}_ci95": np.asarray(getattr(fit, f"{k}_ci")[name]).tolist()
                       for k in ("hit", "false_alarm", "theta") if name in getattr(fit, f"{k}_ci")},
                    "trials_safe_unsafe": np.asarray(fit.trials[name]).tolist()}

        return {
            "command": command, "sensor": self.sensor, "weights_sha256": self.weights_sha256,
            "cities": list(self.seeds), "altitudes_m": list(self.altitudes),
            "cells": {"fitted": int(sum(n for _, n in self.prior_cells.values())),
                      "left_out_truth_changed": self.left_out_cells},
            "groups": {name: sensor(g, name) for name in g.groups},
            "pooled": sensor(p, "all"),
            "likelihood_ratio_test": {"statistic": self.lr_test[0], "df": self.lr_test[1],
                                      "p_value": self.lr_test[2]},
            "priors": {nm: {"pi": self.prior_safe[nm], "pi_ci95": list(self.prior_safe_ci[nm]),
                            "safe_total": list(self.prior_cells[nm]),
                            "city_beta": None if nm not in self.city_spread else list(self.city_spread[nm]),
                            "belief_beta": list(beta_prior(self.prior_safe[nm]))}
                       for nm in self.prior_safe},
            "prior_concentration": PRIOR_CONCENTRATION,
            "site_model": {"touchdown": self.touchdown.as_dict(),
                           "touchdown_model": self.touchdown.describe(),
                           "sizes": {str(k): f.as_dict() for k, f in sorted(self.sites.items())}},
            "recovery": self.recovery,
        }


def cell_histories(table: ViewTable) -> dict[str, np.ndarray]:
    """Per (city, cell) with a trial: ``seed``, ``cell``, ``label``, ``outcomes`` (n, L) int8 (-1 no
    trial), ``safe`` (surface safe at every trial) and ``steady`` (the same truth at every trial)."""
    t = table.trials()
    levels = len(table.altitudes)
    key = t["seed"].astype(np.int64) * (1 << 32) + t["cell"]
    uniq, inverse = np.unique(key, return_inverse=True)
    outcomes = np.full((uniq.size, levels), -1, dtype=np.int8)
    outcomes[inverse, t["level"]] = t["outcome"]
    labels = np.zeros(uniq.size, dtype=np.int64)
    labels[inverse] = t["prior_label"]
    safe_any = np.zeros(uniq.size, dtype=bool)
    safe_all = np.ones(uniq.size, dtype=bool)
    np.logical_or.at(safe_any, inverse, t["surface"])
    np.logical_and.at(safe_all, inverse, t["surface"])
    return {"seed": uniq >> 32, "cell": uniq & ((1 << 32) - 1), "label": labels, "outcomes": outcomes,
            "safe": safe_all, "steady": safe_any == safe_all}


def _histories(cells: dict[str, np.ndarray], mask: np.ndarray, altitudes) -> Histories:
    m = mask & cells["steady"]
    return Histories.from_cells(cells["label"][m], cells["outcomes"][m], cells["safe"][m], altitudes)


def _fit(cells: dict[str, np.ndarray], mask: np.ndarray, altitudes, groups, intervals: bool) -> SensorFit:
    """The grouped sensor fit of the site labels' cells under ``mask``, with priors of every label."""
    site = np.isin(cells["label"], [BY_NAME[n].id for n in SITE_LABELS])
    fit = fit_sensor(_histories(cells, mask & site, altitudes), groups, intervals=intervals)
    _add_priors(fit, _histories(cells, mask, altitudes))
    return fit


def _add_priors(fit: SensorFit, h: Histories) -> None:
    """Priors of every label of ``h`` (those fit_sensor did not see, e.g. roads), Jeffreys."""
    names = np.array([BY_ID[int(i)].name for i in h.labels])
    for nm in sorted(set(names.tolist()) - set(fit.prior_safe), key=lambda s: BY_NAME[s].id):
        sel = names == nm
        k, n = int(h.safe[sel].sum()), int(h.safe[sel].sum() + h.unsafe[sel].sum())
        fit.prior_cells[nm] = (k, n)
        fit.prior_safe[nm] = (k + 0.5) / (n + 1.0)
        fit.prior_safe_ci[nm] = (0.0 if k == 0 else float(stats.beta.ppf(0.025, k, n - k + 1)),
                                 1.0 if k == n else float(stats.beta.ppf(0.975, k + 1, n - k)))


def site_union_bounds(fit: SensorFit, cells: dict[str, np.ndarray], sites: SiteTable, shape,
                      altitudes) -> np.ndarray:
    """(n,) union bound U = 1 - sum (1 - Pr(safe | trials)) over each site's k x k cells (of
    :data:`SITE_LABELS`), under ``fit``; a cell without a trial counts as unsafe (1 - p = 1)."""
    rows, cols = shape
    k = sites.k
    post = {}
    site_labels = np.isin(cells["label"], [BY_NAME[n].id for n in SITE_LABELS])
    for s in np.unique(sites.seed):
        m = (cells["seed"] == s) & site_labels
        h = Histories(cells["label"][m], cells["outcomes"][m], np.ones(int(m.sum()), np.int64),
                      np.zeros(int(m.sum()), np.int64), tuple(altitudes))
        p = np.zeros(rows * cols)
        p[cells["cell"][m]] = fit.posterior_safe(h)
        post[int(s)] = p
    out = np.empty(len(sites))
    di, dj = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    for s in np.unique(sites.seed):
        sel = np.flatnonzero(sites.seed == s)
        flat = (sites.i0[sel, None] + di.ravel()) * cols + (sites.j0[sel, None] + dj.ravel())
        p = post[int(s)][flat]
        out[sel] = 1.0 - np.sum(1.0 - p, axis=1)
    return out


def site_knots(u: np.ndarray, safe: np.ndarray, k: int, edges=U_EDGES, min_sites: float = MIN_SITES,
               cities: np.ndarray | None = None, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0
               ) -> tuple[list[SiteBin], list[list[float]]]:
    """The site model's bins and knots from sites' union bounds ``u`` and safe weights ``safe`` in [0, 1].

    A bin of U with fewer than ``min_sites`` sites merges with the next one up (the last with the one
    below). Each bin's lower bound is the smaller of the one-sided 95% Clopper-Pearson bound of its
    sites and, with ``cities`` (n,) (each site's city), the 5% quantile of its frequency over
    ``resamples`` city-cluster bootstrap draws (cities drawn with replacement, ``seed``): the sites of
    one city overlap and share its streets, so they count as much less than independent trials. Each
    knot, at its bin's mean U, is the least lower bound of its own bin and every bin above it: g never
    decreases and never promises more than any bin's own lower bound. Below the lowest bin, g falls
    linearly to 0 at U = 1 - k^2 (every cell of the k x k site surely unsafe), a bound the
    calibration sites (all of landable prior cells) cannot measure.
    """
    u = np.asarray(u, dtype=np.float64)
    w = np.asarray(safe, dtype=np.float64)
    if u.shape != w.shape or u.ndim != 1 or not u.size:
        raise InputError(f"site_knots needs equal (n,) union bounds and safe weights, got {u.shape}, "
                         f"{w.shape}")
    if cities is not None and np.shape(cities) != u.shape:
        raise InputError(f"site_knots needs each site's city, (n,) = {u.shape}, got {np.shape(cities)}")
    lowest = float(1 - k * k)  # every cell of the site surely unsafe
    idx = np.digitize(u, edges[1:-1])
    counts = np.bincount(idx, minlength=len(edges) - 1)
    groups: list[list[int]] = []
    for b in range(len(edges) - 1):
        if not counts[b]:
            continue
        if groups and sum(counts[x] for x in groups[-1]) < min_sites:
            groups[-1].append(b)
        else:
            groups.append([b])
    if len(groups) > 1 and sum(counts[x] for x in groups[-1]) < min_sites:
        groups[-2].extend(groups.pop())
    boot = None if cities is None else _bootstrap_lower(idx, w, np.asarray(cities), groups, resamples, seed)
    bins = []
    for g, grp in enumerate(groups):
        m = np.isin(idx, grp)
        n, safe_n = float(m.sum()), float(w[m].sum())
        upper = float(stats.beta.ppf(0.95, safe_n + 1, n - safe_n)) if safe_n < n else 1.0
        lower = _lower(safe_n, n) if boot is None else min(_lower(safe_n, n), boot[g])
        bins.append(SiteBin(float(edges[grp[0]]), float(edges[grp[-1] + 1]), float(u[m].mean()), n, safe_n,
                            lower, upper))
    lows = np.minimum.accumulate(np.array([b.lower for b in bins])[::-1])[::-1]
    knots = [[round(b.mean_u, 6), round(float(q), 6)] for b, q in zip(bins, lows, strict=True)]
    if knots[0][0] > lowest:
        knots.insert(0, [lowest, 0.0])
    return bins, knots


def _bootstrap_lower(idx: np.ndarray, w: np.ndarray, cities: np.ndarray, groups: list[list[int]],
                     resamples: int, seed: int) -> np.ndarray:
    """Per bin group, the 5% quantile of its safe frequency when the cities are drawn with
    replacement (a draw that leaves a bin empty is left out of that bin's quantile)."""
    names, city = np.unique(cities, return_inverse=True)
    group_of = np.full(int(idx.max()) + 1, -1)
    for g, grp in enumerate(groups):
        group_of[grp] = g
    gi = group_of[idx]
    shape = (len(names), len(groups))
    sites = np.zeros(shape)
    safe = np.zeros(shape)
    np.add.at(sites, (city, gi), 1.0)
    np.add.at(safe, (city, gi), w)
    draws = np.random.default_rng(seed).integers(0, len(names), size=(resamples, len(names)))
    counts = np.stack([np.bincount(d, minlength=len(names)) for d in draws])  # (resamples, cities)
    n, s = counts @ sites, counts @ safe
    freq = np.where(n > 0, s / np.where(n > 0, n, 1.0), np.nan)
    return np.nanquantile(freq, 0.05, axis=0)


def _lower(k: float, n: float) -> float:
    """One-sided 95% Clopper-Pearson lower bound of k safe in n (weights allowed)."""
    return float(stats.beta.ppf(0.05, k, n - k + 1)) if k > 0 else 0.0


def fit_calibration(views: ViewTable, sites: dict[int, SiteTable], cfg, *, sensor: str, grid_shape,
                    touchdown: TouchdownModel, groups: dict[str, tuple[str, ...]] = GROUPS,
                    weights_sha256: str | None = None, recovery_seed: int | None = 0) -> Calibration:
    """Fit the calibration of ``views`` and ``sites`` (several cities; see the module docstring): the
    sensor and priors, and the site model of every site size of ``sites`` (site edge k -> the sites
    of k x k cells), the touchdowns around each site falling as ``touchdown`` says.

    Raises
    ------
    InputError
        Fewer than two cities (the site model is cross-fitted), or too few trials for a group at a
        level (:func:`~landsite.experiments.sensor_fit.fit_sensor` names the group, level and counts).
    """
    from landsite.levels import levels_of

    cells = cell_histories(views)
    seeds = tuple(int(s) for s in np.unique(cells["seed"]))
    if len(seeds) < 2:
        raise InputError(f"a calibration needs at least 2 cities (the site model is cross-fitted), got "
                         f"{len(seeds)}: {list(seeds)}")
    alts = views.altitudes
    everything = np.ones(cells["seed"].size, dtype=bool)
    grouped = _fit(cells, everything, alts, groups, intervals=True)
    site = np.isin(cells["label"], [BY_NAME[n].id for n in SITE_LABELS])
    members = tuple(n for g in groups.values() for n in g)
    pooled = fit_sensor(_histories(cells, everything & site, alts), {"all": members}, intervals=True)
    lr = likelihood_ratio_test(pooled, grouped)
    spread = {}
    for nm in SITE_LABELS:
        sel = cells["steady"] & (cells["label"] == BY_NAME[nm].id)
        k = np.array([int(cells["safe"][sel & (cells["seed"] == s)].sum()) for s in seeds])
        n = np.array([int((sel & (cells["seed"] == s)).sum()) for s in seeds])
        if (n > 0).sum() >= 2:
            spread[nm] = fit_priors(k[n > 0], n[n > 0])
    # the site models, cross-fitted over two folds of cities; the same sites scored again on their
    # survey and confirm trials alone (the levels between left out)
    wts = touchdown.weights()
    fold = np.isin(cells["seed"], seeds[::2])
    direct = {**cells, "outcomes": cells["outcomes"].copy()}
    direct["outcomes"][:, 1:-1] = -1
    u = {(k, d): np.empty(len(t)) for k, t in sites.items() for d in (False, True)}
    for held in (True, False):
        fit = _fit(cells, fold != held, alts, groups, intervals=False)
        for k, table in sites.items():
            sel = np.isin(table.seed, seeds[::2]) == held
            for d, histories in ((False, cells), (True, direct)):
                u[k, d][sel] = site_union_bounds(fit, histories, table.subset(sel), grid_shape, alts)
    fits = {}
    for k, table in sites.items():
        safe = table.touchdown_safe.astype(np.float64) @ wts
        bins, knots = site_knots(u[k, False], safe, k, cities=table.seed)
        clear_bins, clear_knots = site_knots(u[k, False], table.clear.astype(np.float64), k,
                                             cities=table.seed)
        fits[k] = SiteFit(k, bins, knots, clear_bins, clear_knots,
                          site_knots(u[k, True], safe, k, cities=table.seed)[0])
    cal = Calibration(sensor, seeds, alts, grouped, pooled, lr, dict(grouped.prior_safe),
                      dict(grouped.prior_cells), dict(grouped.prior_safe_ci), spread, fits, touchdown,
                      int((~cells["steady"]).sum()), tuple(lv.budget_s for lv in levels_of(cfg)),
                      weights_sha256)
    if recovery_seed is not None:
        cal.recovery = recovery(grouped, np.random.default_rng(recovery_seed))
    return cal


def recovery(fitted: SensorFit, rng: np.random.Generator, cells_per_label: int = 20000) -> dict:
    """Draw histories from ``fitted`` (known values), fit them again: per group and level, the true
    value, the estimate and its 95% interval, and whether the interval holds the truth."""
    names = [n for g in fitted.groups.values() for n in g]
    h = simulate(fitted, dict.fromkeys(names, cells_per_label), rng, observe=0.9)
    again = fit_sensor(h, fitted.groups, intervals=True)
    out = {}
    for g in fitted.groups:
        rows = []
        for k in ("hit", "false_alarm", "theta"):
            for lv in range(len(fitted.altitudes)):
                if k == "theta" and lv == 0:
                    continue
                lo, hi = getattr(again, f"{k}_ci")[g][lv]
                true = float(getattr(fitted, k)[g][lv])
                rows.append({"parameter": k, "level": lv + 1, "true": true,
                             "estimate": float(getattr(again, k)[g][lv]), "ci95": [float(lo), float(hi)],
                             "covered": bool(lo <= true <= hi)})
        out[g] = rows
    return out


def mission_levels(cfg):
    """``cfg`` with the levels a mission flies from ``flight.start_altitude``: its ceiling lowered to
    the level it surveys first (:func:`landsite.mission.plan.survey_level`), so that a calibration's
    histories start where a mission's do (the first level's trial depends on none before it)."""
    from landsite.config import replace
    from landsite.levels import levels_of
    from landsite.mission.plan import survey_level

    alts = [lv.altitude for lv in levels_of(cfg)]
    first = alts[survey_level(alts, cfg.flight.start_altitude, cfg.sensing.level_tolerance)]
    return cfg if first >= cfg.mission.ceiling_m else replace(cfg, mission={"ceiling_m": first})


def shipped_touchdown() -> TouchdownModel:
    """The touchdown model the shipped calibration was fitted with (its provenance holds it), so
    that a calibration of another sensor keeps the measured touchdowns."""
    import json

    from landsite.config import CALIBRATION_FILE

    site = json.loads(CALIBRATION_FILE.with_suffix(".json").read_text(encoding="utf-8"))["site_model"]
    return TouchdownModel.from_dict(site["touchdown"])


def measured_touchdowns(path, strategy: str = "ours") -> TouchdownModel:
    """The :class:`TouchdownModel` measured by an evaluation (its ``results.parquet``: the
    touchdowns of ``strategy``, :func:`landsite.experiments.touchdown.measured`), its source the
    evaluation's strategy, sensor and seeds (not the file's path)."""
    from landsite.errors import FileFormatError
    from landsite.experiments.summary import read_parquet
    from landsite.experiments.touchdown import measured

    try:
        rows = read_parquet(path)
    except (OSError, ValueError) as exc:
        raise FileFormatError(f"{str(path)!r} is not an evaluation's results.parquet ({exc})") from None
    if rows and "touchdown_offset_x_m" not in rows[0]:
        raise FileFormatError(f"{str(path)!r} holds no measured touchdowns (an evaluation from before "
                              "landsite measured them: fly it again)")
    mine = [r for r in rows if r["strategy"] == strategy]
    seeds = sorted(int(r["seed"]) for r in mine)
    sensors = sorted({str(r["sensor"]) for r in mine})
    source = (f"landsite evaluate: {strategy}, sensor {', '.join(sensors)}, seeds {seeds[0]}-{seeds[-1]}"
              if mine else str(path))
    return measured(rows, strategy, source=source)


def touchdown_delay(cfg) -> float:
    """Seconds from a mission's confirm view to its touchdown (s): the descent from the confirm
    level at ``flight.max_vertical_speed`` (the evaluation measures the real one: ``flight_time_s``
    less ``declared_time_s``)."""
    return float(cfg.mission.levels[-1] / cfg.flight.max_vertical_speed)


#: The files of one calibration set, written together (:func:`landsite.files.staged_set`).
CALIBRATION_FILES = ("calibration.toml", "calibration.json", "report.md", "success_by_level.png",
                     "altitude_curve.png", "site_model.png")


def run_calibration(cfg, sensor: str, seeds, out, *, region_m: float = 240.0, delay_s: float | None = None,
                    touchdown: TouchdownModel | None = None, command: str = "", progress=None,
                    overwrite: bool = False) -> dict[str, object]:
    """Collect the calibration cities ``seeds`` (each kept in ``out/cities/<seed>.npz``, so that an
    interrupted run goes on where it stopped), fit them and write :data:`CALIBRATION_FILES` into ``out``
    as one set. Returns {name: path}. ``out`` is refused when another command wrote it, unless
    ``overwrite`` (:func:`landsite.files.output_dir`).

    Every level under the ceiling is flown (the oracle's fit reads them all); the calibration is
    fitted on the trials of the levels a mission flies from ``flight.start_altitude``
    (:func:`mission_levels`), so that its histories start where a mission's do. The sites are
    judged ``delay_s`` s after the last view (None: :func:`touchdown_delay`), the touchdowns around
    each falling as ``touchdown`` says (None: :func:`shipped_touchdown`, the offsets the shipped
    calibration was fitted with); the measured trial rates are compared with the configuration's
    sensor model when it has one (rates per level or per group; one rate for every level, as a
    collection configuration gives, is no model to compare with); the site models of every size of
    :data:`~landsite.experiments.calibration_data.SITE_SIZES` are fitted. The cities already in
    ``out/cities`` must have been collected with the same sensor, levels, region and
    delay (``out/cities/plan.json``); otherwise :class:`InputError` names the difference.
    """
    from pathlib import Path

    from landsite.experiments.calibration_data import (
        SEED_START,
        SITE_SIZES,
        collect_city,
        load_city,
        save_city,
    )
    from landsite.files import output_dir
    from landsite.world.city import city_grid

    seeds = [int(s) for s in seeds]
    bad = [s for s in seeds if not SEED_START <= s < SEED_START + 50000]
    if bad:
        raise InputError(f"calibration seeds must be in [{SEED_START}, {SEED_START + 50000}) (kept apart "
                         f"from mission, evaluation and training seeds), got {bad[0]}")
    if len(seeds) < 2:
        raise InputError(f"--cities must be at least 2 (the site model is cross-fitted), got {len(seeds)}")
    report = progress or (lambda event, info: None)
    out = Path(out)
    with output_dir(out, command="calibrate", owns=("cities", *CALIBRATION_FILES), overwrite=overwrite):
        cities = out / "cities"
        cities.mkdir(exist_ok=True)
        delay_s = touchdown_delay(cfg) if delay_s is None else float(delay_s)
        if not (math.isfinite(delay_s) and 0.0 <= delay_s <= 600.0):
            raise InputError(f"the touchdown delay must be in [0, 600] s, got {delay_s!r}")
        _keep_plan(cities, {"sensor": sensor, "altitudes_m": [lv for lv in cfg.mission.flown_levels()],
                            "region_m": float(region_m), "city_size_m": cfg.city.size_m, "delay_s": delay_s})
        views, sites = [], {k: [] for k in SITE_SIZES}
        for n, seed in enumerate(seeds):
            path = cities / f"{seed}.npz"
            if not path.exists():
                report("city", {"seed": seed, "index": n, "cities": len(seeds), "cached": False})
                v, s = collect_city(cfg, seed, sensor, region_m=region_m, delay_s=delay_s, progress=progress)
                save_city(path, v, s, delay_s)
            else:
                report("city", {"seed": seed, "index": n, "cities": len(seeds), "cached": True})
                v, s, _ = load_city(path)
            views.append(v)
            for k in SITE_SIZES:
                sites[k].append(s[k])
        report("fit", {"cities": len(seeds)})
        grid = city_grid(cfg).coarsen(cfg.grid.cell_size)[0]  # the belief grid of every city
        weights = None
        if sensor == "bisenet":
            from landsite.segmentation.segmenter import SHIPPED_WEIGHTS, read_sidecar

            weights = read_sidecar(cfg.segmentation.weights or SHIPPED_WEIGHTS)["sha256"]
        fitted = mission_levels(cfg)
        flown = ViewTable.concat(views).from_level(len(cfg.mission.flown_levels())
                                                   - len(fitted.mission.flown_levels()))
        cal = fit_calibration(flown, {k: SiteTable.concat(t) for k, t in sites.items()}, fitted,
                              sensor=sensor, grid_shape=grid.shape,
                              touchdown=touchdown or shipped_touchdown(), weights_sha256=weights)
        modelled = fitted.sensing.groups or any(isinstance(getattr(fitted.sensing, f), list)
                                                for f in ("theta", "hit", "false_alarm"))
        return write_calibration(cal, flown, out, command, configured=fitted if modelled else None)


def _keep_plan(cities, plan: dict) -> None:
    """Write ``plan`` (how the cities are collected) as ``cities/plan.json``, or check it against the
    one there: :class:`InputError` names the first difference (cities of another plan cannot mix)."""
    import json

    from landsite.files import atomic_path
    from landsite.inputs import parse_json, read_text

    path = cities / "plan.json"
    if not path.exists():
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(plan, indent=1), encoding="utf-8")
        return
    old = parse_json(read_text(path, "calibration plan"), str(path))
    old = old if isinstance(old, dict) else {}
    for key, mine in plan.items():
        if old.get(key) != mine:
            raise InputError(f"the cities in {str(cities)!r} were collected with {key} {old.get(key)!r}, "
                             f"this run has {mine!r}: use another --out")


#: Largest difference between a measured trial rate and the configured sensor model's that the
#: calibration report passes (per group and level, and pooled over the site labels).
RATE_TOLERANCE = 0.06


def against_configuration(views: ViewTable, cfg) -> dict:
    """The trial rates measured in ``views`` (:func:`~landsite.experiments.calibration_data.trial_rates`,
    per calibration group and pooled over :data:`SITE_LABELS`) beside the hit and false-alarm rates
    the configuration ``cfg`` flies with (:func:`config_fit`; pooled: weighted by the measured trials),
    level by level: {group: {hit, hit_configured, false_alarm, false_alarm_configured, safe, unsafe}}.

    On cities the calibration was not fitted on, this is the check that the configured sensor model
    predicts the sensor: a configured rate more than :data:`RATE_TOLERANCE` from the measured one is
    marked in the report.
    """
    from landsite.experiments.calibration_data import trial_rates

    fit = config_fit(cfg)
    if tuple(fit.altitudes) != tuple(views.altitudes):
        raise InputError(f"the views' levels {list(views.altitudes)} m are not the configuration's "
                         f"{list(fit.altitudes)} m")
    groups = {**GROUPS, "pooled": SITE_LABELS}
    r = trial_rates(views, groups)
    by_label = trial_rates(views, {lab: (lab,) for lab in SITE_LABELS})
    row = {lab: n for n, lab in enumerate(by_label.groups)}
    out = {}
    for g, (name, labels) in enumerate(groups.items()):
        rows = {"hit": r.hit[g], "false_alarm": r.false_alarm[g], "safe": r.safe[g], "unsafe": r.unsafe[g]}
        for key, n in (("hit", "safe"), ("false_alarm", "unsafe")):  # the model's rate of these trials
            w = np.array([getattr(by_label, n)[row[lab]] for lab in labels], dtype=np.float64)
            model = np.array([getattr(fit, key)[fit.group_of(lab)] for lab in labels])  # (labels, L)
            rows[f"{key}_configured"] = (model * w).sum(0) / np.maximum(w.sum(0), 1.0)
        out[name] = {k: np.asarray(v).tolist() for k, v in rows.items()}
    return out


def write_calibration(cal: Calibration, views: ViewTable, out, command: str,
                      configured=None) -> dict[str, object]:
    """Write the fragment, its provenance, the report and its figures into ``out`` (created if need be)
    as one set: a failure leaves an earlier set there intact. With ``configured`` (the configuration
    the cities were flown with) the provenance and the report also hold the measured trial rates
    against that configuration's sensor model (:func:`against_configuration`)."""
    import json
    from pathlib import Path

    from landsite.experiments.sensor_fit import success_by_level
    from landsite.files import staged_set
    from landsite.report.calibration import (
        plot_altitude_curve,
        plot_site_model,
        plot_success_by_level,
        report_markdown,
    )
    from landsite.report.plots import save_figure

    cells = cell_histories(views)
    site = np.isin(cells["label"], [BY_NAME[n].id for n in SITE_LABELS])
    h = _histories(cells, site, views.altitudes)
    prov = cal.provenance(command)
    if configured is not None:
        prov["against_configuration"] = {"tolerance": RATE_TOLERANCE,
                                         "groups": against_configuration(views, configured)}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with staged_set(out, CALIBRATION_FILES) as tmp:
        (tmp / "calibration.toml").write_text(cal.fragment(command), encoding="utf-8")
        (tmp / "calibration.json").write_text(json.dumps(prov, indent=1), encoding="utf-8")
        (tmp / "report.md").write_text(report_markdown(prov, "calibration.toml"), encoding="utf-8")
        save_figure(plot_success_by_level(success_by_level(h, cal.grouped), views.altitudes),
                    tmp / "success_by_level.png")
        save_figure(plot_altitude_curve(prov), tmp / "altitude_curve.png")
        save_figure(plot_site_model(prov), tmp / "site_model.png")
    return {name: out / name for name in CALIBRATION_FILES}


def config_fit(cfg) -> SensorFit:
    """The sensor model and priors a configuration flies with, as a :class:`SensorFit` over its flown
    levels (:func:`landsite.levels.levels_of`): one group per ``[sensing.groups]`` entry, the
    ``[sensing]`` rates for the site labels in none (group ``"default"``), and Pr(safe) of every label
    the mean of its prior Beta. Used to check a shipped calibration against fresh trials."""
    from landsite.levels import levels_of
    from landsite.prior import prior_table

    levels = levels_of(cfg)
    groups = {name: tuple(g.labels) for name, g in cfg.sensing.groups.items()}
    rest = tuple(n for n in SITE_LABELS if not any(n in g for g in groups.values()))
    if rest:
        groups["default"] = rest
    fit = SensorFit(tuple(lv.altitude for lv in levels), groups, {}, {}, {}, 0.0, 0)
    for name, members in groups.items():
        rates = [lv.rates_of(members[0]) for lv in levels]
        fit.hit[name] = np.array([r.hit for r in rates])
        fit.false_alarm[name] = np.array([r.false_alarm for r in rates])
        fit.theta[name] = np.array([r.theta for r in rates])
    for name, (a, b) in prior_table(cfg.prior.table).items():
        fit.prior_safe[name] = a / (a + b)
    return fit
