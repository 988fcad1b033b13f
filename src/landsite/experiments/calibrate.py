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
* the **site model** g (:class:`landsite.belief.decision.SiteModel`), cross-fitted: the cities are
  split into two folds by seed; the sensor fitted on one fold gives every site of the other its
  union bound U over its cells' posteriors, and the truth of a touchdown near the site's centre
  (weighted over :data:`~landsite.experiments.calibration_data.TOUCHDOWN_OFFSETS` by the navigation's
  Gaussian error, ``flight.gnss_sigma`` per axis) says how often sites of that U are safe. g is the
  isotonic (non-decreasing) regression of that frequency on U, over bins of U that hold at least
  :data:`MIN_SITES` sites, each knot at the lower end of its bin's one-sided 95% interval
  (:func:`site_knots`), so that the declared probability does not promise more than the data show.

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
from landsite.experiments.calibration_data import GROUPS, SITE_LABELS, TOUCHDOWN_OFFSETS, SiteTable, ViewTable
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
from landsite.labels import BY_ID, BY_NAME, LABELS

#: Fewest sites (by weight) a bin of U needs to give a knot of the site model.
MIN_SITES = 200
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
    bins: list[SiteBin]
    knots: list[list[float]]
    touchdown_sigma_m: float
    left_out_cells: int
    weights_sha256: str | None = None
    recovery: dict = field(default_factory=dict)

    def fragment(self, command: str) -> str:
        """The configuration fragment (TOML) ``landsite fly --config`` accepts."""
        g = self.grouped
        p = self.pooled

        def arr(v) -> str:
            return "[" + ", ".join(f"{float(x):.6g}" for x in v) + "]"

        theta0 = lambda t: [0.0, *list(t[1:])]  # noqa: E731 - the first level has no trial before it
        lines = [f"# {command}", "# Calibration of the sensor; provenance in the JSON file beside this one.",
                 "", "[mission]", f"levels = {arr(self.altitudes)}",
                 "site_calibration = [" + ", ".join(f"[{u:.6g}, {q:.6g}]" for u, q in self.knots) + "]",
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
            "site_model": {"touchdown_sigma_m": self.touchdown_sigma_m, "knots": self.knots,
                           "bins": [b.__dict__.copy() for b in self.bins]},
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


def touchdown_weights(sigma_m: float) -> np.ndarray:
    """(25,) weights of :data:`TOUCHDOWN_OFFSETS` under a Gaussian touchdown error of ``sigma_m`` per
    axis (normalised over the lattice)."""
    if not sigma_m > 0:
        raise InputError(f"the touchdown error must be > 0 m, got {sigma_m!r}")
    w = np.exp(-0.5 * np.sum(TOUCHDOWN_OFFSETS ** 2, axis=1) / sigma_m ** 2)
    return w / w.sum()


def site_knots(u: np.ndarray, safe: np.ndarray, k: int, edges=U_EDGES, min_sites: float = MIN_SITES
               ) -> tuple[list[SiteBin], list[list[float]]]:
    """The site model's bins and knots from sites' union bounds ``u`` and safe weights ``safe`` in [0, 1].

    A bin of U with fewer than ``min_sites`` sites merges with the next one up (the last with the one
    below). The bins' safe frequencies are made non-decreasing in U (pool adjacent violators, by
    sites), and each knot is the one-sided 95% Clopper-Pearson lower bound of its bin at that
    frequency, placed at the bin's mean U: the declared probability never promises more than the
    calibration sites show. Below the lowest bin, g falls linearly to 0 at U = 1 - k^2 (every cell
    of the k x k site surely unsafe), a bound the calibration sites (all of landable prior cells)
    cannot measure.
    """
    u = np.asarray(u, dtype=np.float64)
    w = np.asarray(safe, dtype=np.float64)
    if u.shape != w.shape or u.ndim != 1 or not u.size:
        raise InputError(f"site_knots needs equal (n,) union bounds and safe weights, got {u.shape}, "
                         f"{w.shape}")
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
    bins = []
    for grp in groups:
        m = np.isin(idx, grp)
        n, safe_n = float(m.sum()), float(w[m].sum())
        upper = float(stats.beta.ppf(0.95, safe_n + 1, n - safe_n)) if safe_n < n else 1.0
        bins.append(SiteBin(float(edges[grp[0]]), float(edges[grp[-1] + 1]), float(u[m].mean()), n, safe_n,
                            _lower(safe_n, n), upper))
    freq = _isotonic(np.array([b.frequency for b in bins]), np.array([b.sites for b in bins]))
    knots, last = [], 0.0
    for b, f in zip(bins, freq, strict=True):
        last = max(last, _lower(f * b.sites, b.sites))
        knots.append([round(b.mean_u, 6), round(last, 6)])
    if knots[0][0] > lowest:
        knots.insert(0, [lowest, 0.0])
    return bins, knots


def _lower(k: float, n: float) -> float:
    """One-sided 95% Clopper-Pearson lower bound of k safe in n (weights allowed)."""
    return float(stats.beta.ppf(0.05, k, n - k + 1)) if k > 0 else 0.0


def _isotonic(y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted non-decreasing least-squares fit of ``y`` (pool adjacent violators)."""
    vals, wts, sizes = [], [], []
    for yi, wi in zip(y, w, strict=True):
        vals.append(float(yi))
        wts.append(float(wi))
        sizes.append(1)
        while len(vals) > 1 and vals[-2] > vals[-1]:
            v = (vals[-2] * wts[-2] + vals[-1] * wts[-1]) / (wts[-2] + wts[-1])
            vals[-2:], wts[-2:], sizes[-2:] = [v], [wts[-2] + wts[-1]], [sizes[-2] + sizes[-1]]
    return np.repeat(vals, sizes)


def fit_calibration(views: ViewTable, sites: SiteTable, cfg, *, sensor: str, grid_shape,
                    groups: dict[str, tuple[str, ...]] = GROUPS, weights_sha256: str | None = None,
                    recovery_seed: int | None = 0) -> Calibration:
    """Fit the calibration of ``views`` and ``sites`` (several cities; see the module docstring).

    Raises
    ------
    InputError
        Fewer than two cities (the site model is cross-fitted), or too few trials for a group at a
        level (:func:`~landsite.experiments.sensor_fit.fit_sensor` names the group, level and counts).
    """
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
    # the site model, cross-fitted over two folds of cities
    sigma = float(cfg.flight.gnss_sigma) if cfg.flight.navigation_noise else 0.5
    wts = touchdown_weights(sigma)
    fold = np.isin(cells["seed"], seeds[::2])
    site_fold = np.isin(sites.seed, seeds[::2])
    u = np.empty(len(sites))
    for held in (True, False):
        fit = _fit(cells, fold != held, alts, groups, intervals=False)
        sel = site_fold == held
        part = SiteTable(sites.seed[sel], sites.i0[sel], sites.j0[sel], sites.touchdown_safe[sel], sites.k)
        u[sel] = site_union_bounds(fit, cells, part, grid_shape, alts)
    safe = sites.touchdown_safe.astype(np.float64) @ wts
    bins, knots = site_knots(u, safe, sites.k)
    cal = Calibration(sensor, seeds, alts, grouped, pooled, lr, dict(grouped.prior_safe),
                      dict(grouped.prior_cells), dict(grouped.prior_safe_ci), spread, bins, knots, sigma,
                      int((~cells["steady"]).sum()), weights_sha256)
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


#: The files of one calibration set, written together (:func:`landsite.files.staged_set`).
CALIBRATION_FILES = ("calibration.toml", "calibration.json", "report.md", "success_by_level.png",
                     "altitude_curve.png", "site_model.png")


def run_calibration(cfg, sensor: str, seeds, out, *, region_m: float = 240.0, command: str = "",
                    progress=None, overwrite: bool = False) -> dict[str, object]:
    """Collect the calibration cities ``seeds`` (each kept in ``out/cities/<seed>.npz``, so that an
    interrupted run goes on where it stopped), fit them and write :data:`CALIBRATION_FILES` into ``out``
    as one set. Returns {name: path}. ``out`` is refused when another command wrote it, unless
    ``overwrite`` (:func:`landsite.files.output_dir`).

    The cities already in ``out/cities`` must have been collected with the same sensor, levels and
    region (``out/cities/plan.json``); otherwise :class:`InputError` names the difference.
    """
    import json
    from pathlib import Path

    from landsite.experiments.calibration_data import SEED_START, collect_city, load_city, save_city
    from landsite.files import atomic_path, output_dir
    from landsite.inputs import parse_json, read_text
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
        plan = {"sensor": sensor, "altitudes_m": [lv for lv in cfg.mission.flown_levels()],
                "region_m": float(region_m), "city_size_m": cfg.city.size_m}
        plan_path = cities / "plan.json"
        if plan_path.exists():
            old = parse_json(read_text(plan_path, "calibration plan"), str(plan_path))
            old = old if isinstance(old, dict) else {}
            for key, mine in plan.items():
                if old.get(key) != mine:
                    raise InputError(f"the cities in {str(cities)!r} were collected with {key} "
                                     f"{old.get(key)!r}, this run has {mine!r}: use another --out")
        else:
            with atomic_path(plan_path) as tmp:
                tmp.write_text(json.dumps(plan, indent=1), encoding="utf-8")
        views, sites = [], []
        for n, seed in enumerate(seeds):
            path = cities / f"{seed}.npz"
            if not path.exists():
                report("city", {"seed": seed, "index": n, "cities": len(seeds), "cached": False})
                v, s = collect_city(cfg, seed, sensor, region_m=region_m, progress=progress)
                save_city(path, v, s)
            else:
                report("city", {"seed": seed, "index": n, "cities": len(seeds), "cached": True})
                v, s = load_city(path)
            views.append(v)
            sites.append(s)
        report("fit", {"cities": len(seeds)})
        grid = city_grid(cfg).coarsen(cfg.grid.cell_size)[0]  # the belief grid of every city
        weights = None
        if sensor == "bisenet":
            from landsite.segmentation.segmenter import SHIPPED_WEIGHTS, read_sidecar

            weights = read_sidecar(cfg.segmentation.weights or SHIPPED_WEIGHTS)["sha256"]
        cal = fit_calibration(ViewTable.concat(views), SiteTable.concat(sites), cfg, sensor=sensor,
                              grid_shape=grid.shape, weights_sha256=weights)
        return write_calibration(cal, ViewTable.concat(views), out, command, configured=cfg)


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
