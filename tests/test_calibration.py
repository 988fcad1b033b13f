"""The calibration: the fitted sensor recovers known values, the fragment is a configuration that
changes the beliefs as it should, the site model never promises more than its sites show, the
shipped calibration still describes the shipped BiSeNet, and bad input is refused with nothing
written."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
from scipy import stats

from landsite.belief import posterior
from landsite.belief.decision import SiteModel
from landsite.cli import main
from landsite.config import CALIBRATION_FILE, load_config, replace
from landsite.errors import ConfigError, InputError
from landsite.experiments import calibrate as cal
from landsite.experiments.calibration_data import (
    SITE_LABELS,
    SITE_SIZES,
    TOUCHDOWN_OFFSETS,
    VIEW_FIELDS,
    SiteTable,
    ViewTable,
    trial_rates,
)
from landsite.experiments.sensor_fit import (
    PRIOR_CONCENTRATION,
    SensorFit,
    beta_prior,
    fit_sensor,
    simulate,
    success_given_truth,
)
from landsite.experiments.touchdown import TouchdownModel
from landsite.labels import BY_NAME
from landsite.levels import levels_of

ALTS = (120.0, 80.0, 40.0)
#: Synthetic calibration cities enough for the site model's city-cluster bounds to reach 0.99.
EIGHT = tuple(range(50000, 50008))
#: Every synthetic touchdown on its site's centre.
AT_CENTRE = TouchdownModel(offsets=np.zeros((1, 2)))


def known_fit(strong: bool = False) -> SensorFit:
    """A sensor with known values: a weak pavement and a better grass, dependent trials (``strong``:
    a sensor good enough for a site to reach the default risk after three levels)."""
    groups = {"pavement": ("sidewalk", "plaza"), "grass": ("grass",)}
    f = SensorFit(ALTS, groups, {}, {}, {}, 0.0, 0)
    if strong:
        f.hit = {"pavement": np.array([0.9, 0.92, 0.95]), "grass": np.array([0.92, 0.93, 0.96])}
        f.false_alarm = {"pavement": np.array([0.05, 0.04, 0.03]), "grass": np.array([0.05, 0.05, 0.04])}
        f.theta = {"pavement": np.array([0.0, 0.1, 0.1]), "grass": np.array([0.0, 0.1, 0.15])}
    else:
        f.hit = {"pavement": np.array([0.5, 0.45, 0.6]), "grass": np.array([0.6, 0.7, 0.75])}
        f.false_alarm = {"pavement": np.array([0.12, 0.08, 0.16]), "grass": np.array([0.1, 0.12, 0.2])}
        f.theta = {"pavement": np.array([0.0, 0.4, 0.5]), "grass": np.array([0.0, 0.5, 0.45])}
    f.prior_safe = {"sidewalk": 0.6, "plaza": 0.65, "grass": 0.77}
    return f


def test_parameter_recovery_finds_known_rates_and_theta_within_their_intervals():
    # GIVEN histories drawn from known values (a tenth of the trials missing)
    truth = known_fit()
    h = simulate(truth, {"sidewalk": 20000, "plaza": 20000, "grass": 20000}, np.random.default_rng(3),
                 observe=0.9)
    # WHEN fitted again THEN every value lies within its interval widened to 3.5 sigma, and the 95%
    # intervals hold the truth about as often as they should
    again = fit_sensor(h, truth.groups)
    inside, total = 0, 0
    for g in truth.groups:
        for key in ("hit", "false_alarm", "theta"):
            for lv in range(len(ALTS)):
                if key == "theta" and lv == 0:
                    continue
                lo, hi = getattr(again, f"{key}_ci")[g][lv]
                est, true = getattr(again, key)[g][lv], getattr(truth, key)[g][lv]
                assert abs(est - true) <= 3.5 / 1.96 * (hi - lo) / 2, (g, key, lv, est, true)
                inside += lo <= true <= hi
                total += 1
    assert inside >= 0.8 * total
    # the priors too
    for nm, pi in truth.prior_safe.items():
        lo, hi = again.prior_safe_ci[nm]
        assert lo - 0.01 <= pi <= hi + 0.01
    # and the same recovery run the calibration reports
    rec = cal.recovery(truth, np.random.default_rng(3), cells_per_label=5000)
    assert set(rec) == set(truth.groups) and all(len(rows) == 8 for rows in rec.values())
    assert sum(r["covered"] for rows in rec.values() for r in rows) >= 12


def _tables(fit: SensorFit, rng, cities=(50000, 50001), side=40):
    """Synthetic calibration cities: every cell a site label, safe or not in 4 x 4 patches (as
    pavement and lawns are), trials by ``fit``, and the touchdown truth of the sites of every size
    of SITE_SIZES ({k: SiteTable})."""
    cols = {key: [] for key in ("seed", "level", "frame", "time_s", "cell", "prior_label", "surface",
                                "clear", "n_pc", "n_p", "outcome", "best")}
    sites = {k: ([], [], [], [], []) for k in SITE_SIZES}
    for s in cities:
        names = rng.choice(list(SITE_LABELS), side * side)
        patch = rng.random((side // 4, side // 4)) < np.mean(list(fit.prior_safe.values()))
        safe = np.kron(patch, np.ones((4, 4), bool)).ravel()
        out = np.zeros((side * side, len(ALTS)), bool)
        n = np.zeros(side * side)
        wins = np.zeros(side * side)
        for lv in range(len(ALTS)):
            g = [fit.group_of(nm) for nm in names]
            d = np.array([fit.hit[x][lv] for x in g])
            f = np.array([fit.false_alarm[x][lv] for x in g])
            t = np.where(n > 0, np.array([fit.theta[x][lv] for x in g]), 0.0)
            rate = np.divide(wins, n, out=np.zeros_like(n), where=n > 0)
            p = (1 - t) * np.where(safe, d, f) + t * rate
            out[:, lv] = rng.random(side * side) < p
            n += 1
            wins += out[:, lv]
        for lv in range(len(ALTS)):
            m = side * side
            for key, v in (("seed", np.full(m, s)), ("level", np.full(m, lv)), ("frame", np.full(m, lv)),
                           ("time_s", np.zeros(m)), ("cell", np.arange(m)),
                           ("prior_label", np.array([BY_NAME[x].id for x in names])), ("surface", safe),
                           ("clear", np.ones(m, bool)), ("n_pc", np.full(m, 100)),
                           ("n_p", np.where(out[:, lv], 100, 0)), ("outcome", out[:, lv]),
                           ("best", np.ones(m, bool))):
                cols[key].append(v)
        grid_safe = safe.reshape(side, side)
        for k, (seeds, i0s, j0s, tds, clears) in sites.items():
            for i in range(side - k + 1):
                for j in range(side - k + 1):
                    seeds.append(s)
                    i0s.append(i)
                    j0s.append(j)
                    tds.append(np.full(len(TOUCHDOWN_OFFSETS), grid_safe[i:i + k, j:j + k].all()))
                    clears.append(grid_safe[i:i + k, j:j + k].all())
    views = ViewTable({key: np.concatenate(v).astype(VIEW_FIELDS[key]) for key, v in cols.items()}, ALTS)
    return views, {k: SiteTable(*(np.array(c) for c in cols_k), k) for k, cols_k in sites.items()}


def _cfg3():
    """A configuration flying the three levels of the synthetic cities."""
    return load_config(overrides={"mission": {"levels": list(ALTS),
                                              "site_calibration": {3: [[-8.0, 0.0], [1.0, 1.0]]}},
                                  "sensing": {"theta": 0.3, "hit": 0.9, "false_alarm": 0.1, "groups": {}}})


def test_a_fitted_fragment_loads_and_lower_hit_rates_lower_the_beliefs(tmp_path):
    # GIVEN a calibration fitted on synthetic cities of a known sensor
    views, sites = _tables(known_fit(strong=True), np.random.default_rng(5), cities=EIGHT, side=48)
    c = cal.fit_calibration(views, sites, _cfg3(), sensor="oracle", grid_shape=(48, 48), touchdown=AT_CENTRE,
                            groups={"pavement": ("sidewalk", "plaza"), "grass": ("grass",)},
                            recovery_seed=None)
    path = tmp_path / "calibration.toml"
    path.write_text(c.fragment("test"), encoding="utf-8")
    # THEN the fragment is a configuration landsite accepts
    assert main(["config", "--config", str(path)]) == 0
    cfg = load_config(path)
    assert cfg.mission.levels == list(ALTS) and set(cfg.sensing.groups) == {"pavement", "grass"}
    a, b = cfg.prior.table["plaza"]
    assert a + b == pytest.approx(PRIOR_CONCENTRATION) and a / (a + b) == pytest.approx(
        c.prior_safe["plaza"], abs=1e-6)
    lv = levels_of(cfg)
    r = [x.rates_of("plaza") for x in lv]
    assert [x.hit for x in r] == pytest.approx(c.grouped.hit["pavement"], abs=1e-5)
    # and the same trials believe less under lower hit rates
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    pavement = data["sensing"]["groups"]["pavement"]
    pavement["hit"] = [h - 0.1 for h in pavement["hit"]]
    lower = tmp_path / "lower.toml"
    lower.write_text(_toml(data), encoding="utf-8")
    cfg2 = load_config(lower)

    def exc(cfg):
        rr = [x.rates_of("plaza") for x in levels_of(cfg)]
        return posterior(a, b, [1, 1, 1], [x.theta for x in rr], [x.hit for x in rr],
                         [x.false_alarm for x in rr]).exceedance(cfg.mission.kappa)

    assert 1 - exc(cfg2) > 1.2 * (1 - exc(cfg))  # the doubt left grows by a fifth at least
    # the provenance names its cities and counts
    prov = c.provenance("test")
    assert prov["cities"] == list(EIGHT) and prov["groups"]["pavement"]["trials_safe_unsafe"][0][0] > 0
    json.dumps(prov)


def test_the_calibration_set_is_written_whole_and_its_fragment_flies(tmp_path):
    # GIVEN a calibration of synthetic cities
    views, sites = _tables(known_fit(strong=True), np.random.default_rng(11), side=60)
    c = cal.fit_calibration(views, sites, _cfg3(), sensor="oracle", grid_shape=(60, 60), touchdown=AT_CENTRE,
                            groups={"pavement": ("sidewalk", "plaza"), "grass": ("grass",)},
                            recovery_seed=None)
    # WHEN written THEN every file of the set is there, the report names its command and tables,
    # the provenance is the calibration's, and the fragment is a configuration
    files = cal.write_calibration(c, views, tmp_path / "cal", "landsite calibrate --test")
    assert sorted(p.name for p in files.values()) == sorted(cal.CALIBRATION_FILES)
    assert all(p.stat().st_size > 0 for p in files.values())
    md = (tmp_path / "cal" / "report.md").read_text(encoding="utf-8")
    assert "landsite calibrate --test" in md
    assert "## Sensor, per group and level" in md and "## Site model" in md
    assert "scored on their survey and confirm trials alone" in md  # the check of g for direct sites
    prov = json.loads((tmp_path / "cal" / "calibration.json").read_text(encoding="utf-8"))
    assert prov["cities"] == [50000, 50001]
    assert {k: v["knots"] for k, v in prov["site_model"]["sizes"].items()} == {
        str(k): f.knots for k, f in c.sites.items()}
    # one site model per size, each with its own lowest knot, all in the fragment
    assert sorted(c.sites) == list(SITE_SIZES) and [c.sites[k].knots[0] for k in SITE_SIZES] == [
        [1.0 - k * k, 0.0] for k in SITE_SIZES]
    frag = load_config(tmp_path / "cal" / "calibration.toml").mission
    for k in SITE_SIZES:
        footprint, clear = frag.site_maps(k)
        assert np.allclose(footprint, c.sites[k].knots, rtol=1e-5)
        assert np.allclose(clear, c.sites[k].clear_knots, rtol=1e-5)
    assert load_config(tmp_path / "cal" / "calibration.toml").mission.levels == list(ALTS)
    # with the configuration the cities were flown with, the report holds the measured trial rates
    # against its sensor model: the fitted model's own fragment predicts them, a wrong one does not
    fitted = load_config(tmp_path / "cal" / "calibration.toml")
    rates = cal.against_configuration(views, fitted)
    for g in rates.values():
        for key in ("hit", "false_alarm"):
            assert np.allclose(g[key], g[f"{key}_configured"], atol=cal.RATE_TOLERANCE)
    wrong = cal.against_configuration(views, replace(fitted, sensing={
        "groups": {name: {"hit": 0.99} for name in fitted.sensing.groups}}))
    assert max(abs(a - b) for a, b in zip(wrong["pooled"]["hit"], wrong["pooled"]["hit_configured"],
                                          strict=True)) > cal.RATE_TOLERANCE
    cal.write_calibration(c, views, tmp_path / "cal2", "landsite calibrate --test", configured=fitted)
    md = (tmp_path / "cal2" / "report.md").read_text(encoding="utf-8")
    assert "## Measured trial rates against the configured sensor model" in md and "| pooled |" in md
    # and a second write replaces the set as one: no temporary folder is left beside it
    cal.write_calibration(c, views, tmp_path / "cal", "landsite calibrate --test")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal", "cal2"]


def test_a_calibration_is_fitted_on_the_levels_a_mission_flies_from_its_start(tmp_path, monkeypatch):
    # GIVEN cities flown at 120, 80 and 40 m, and missions that start at 100 m (they survey at 80 m)
    views, sites = _tables(known_fit(strong=True), np.random.default_rng(3), side=40)
    import landsite.experiments.calibration_data as collection

    asked = []

    def fake_collect(cfg, seed, sensor, region_m, delay_s=0.0, progress=None):
        asked.append((cfg.mission.flown_levels(), delay_s))
        m = views["seed"] == seed
        return (ViewTable({k: v[m] for k, v in views.columns.items()}, ALTS),
                {k: t.subset(t.seed == seed) for k, t in sites.items()})

    monkeypatch.setattr(collection, "collect_city", fake_collect)
    cfg = load_config(overrides={"mission": {"levels": list(ALTS), "level_budget_s": [30.0, 40.0, 50.0]},
                                 "city": {"size_m": 200.0},
                                 "sensing": {"theta": 0.3, "hit": 0.9, "false_alarm": 0.1, "groups": {}}})
    files = cal.run_calibration(cfg, "oracle", [50000, 50001], tmp_path / "cal", region_m=20.0,
                                touchdown=AT_CENTRE)
    # THEN every level was flown, the sites judged at the descent's delay (40 m at 3 m/s) ...
    assert asked == [(list(ALTS), pytest.approx(40.0 / 3.0))] * 2
    # ... and the fit, its fragment and its provenance hold the levels from 80 m down only
    fitted = load_config(files["calibration.toml"])
    assert fitted.mission.levels == [80.0, 40.0] and fitted.mission.level_budget_s == [40.0, 50.0]
    prov = json.loads(files["calibration.json"].read_text(encoding="utf-8"))
    assert prov["altitudes_m"] == [80.0, 40.0]
    # one rate for every level is no sensor model to compare the measured rates with
    assert "against_configuration" not in prov
    assert json.loads((tmp_path / "cal" / "cities" / "plan.json").read_text())["delay_s"] == pytest.approx(
        40.0 / 3.0)
    higher = replace(cfg, flight={"start_altitude": 130.0})
    assert cal.mission_levels(higher).mission.flown_levels() == list(ALTS)
    with pytest.raises(InputError, match="touchdown delay"):
        cal.run_calibration(cfg, "oracle", [50000, 50001], tmp_path / "cal2", region_m=20.0, delay_s=-1.0)


def test_a_view_table_from_a_level_down_is_a_table_of_those_levels():
    t = table([(0, PLAZA, True, True, True), (1, PLAZA, True, False, True), (1, GRASS, False, False, True)],
              altitudes=(100.0, 40.0))
    low = t.from_level(1)
    assert low.altitudes == (40.0,) and low["level"].tolist() == [0, 0] and low["cell"].tolist() == [1, 2]
    with pytest.raises(InputError, match="not one of the table's 2 levels"):
        t.from_level(2)


def test_a_touchdown_model_puts_its_touchdowns_on_the_lattice_and_drops_none():
    # GIVEN measured touchdowns: two on lattice points, one between two, one beyond the lattice
    m = TouchdownModel(offsets=np.array([[0.0, 0.0], [0.25, 0.0], [-0.1, 0.5], [3.0, 0.0]]))
    w = m.weights()
    at = {tuple(p): n for n, p in enumerate(TOUCHDOWN_OFFSETS)}
    # THEN each falls on its nearest point, and the one beyond counts against every site (weight lost)
    assert w[at[(0.0, 0.0)]] == w[at[(0.25, 0.0)]] == w[at[(0.0, 0.5)]] == 0.25
    assert w.sum() == pytest.approx(0.75)
    # AND a Gaussian's weights are its mass around each point: beyond the lattice's 2.625 m, none
    g = TouchdownModel(sigma_m=1.0).weights()
    assert g.sum() == pytest.approx((stats.norm.cdf(2.625) - stats.norm.cdf(-2.625)) ** 2, rel=1e-12)
    assert g[at[(0.0, 0.0)]] == pytest.approx((stats.norm.cdf(0.125) - stats.norm.cdf(-0.125)) ** 2)
    # AND the model round-trips through a calibration's provenance
    assert np.array_equal(TouchdownModel.from_dict(m.as_dict()).weights(), w)
    assert TouchdownModel.from_dict(TouchdownModel(sigma_m=0.3).as_dict()).sigma_m == 0.3
    for bad in ({}, {"sigma_m": 0.0}, {"offsets": np.zeros((0, 2))}, {"offsets": np.full((2, 2), np.nan)},
                {"offsets": np.zeros((2, 2)), "sigma_m": 1.0}):
        with pytest.raises(InputError):
            TouchdownModel(**bad)


def test_the_measured_touchdowns_come_from_an_evaluations_results(tmp_path):
    from landsite.errors import FileFormatError
    from landsite.experiments.summary import COLUMNS, write_parquet

    rows = [{**dict.fromkeys(COLUMNS), "strategy": s, "seed": n, "touchdown_offset_x_m": x,
             "touchdown_offset_y_m": y} for n, (s, x, y) in enumerate(
        [("ours", 0.1, -0.2), ("ours", None, None), ("omniscient", 1.0, 1.0), ("ours", 0.3, 0.0)])]
    path = write_parquet(tmp_path / "results.parquet", rows)
    m = cal.measured_touchdowns(path)
    # its source is the evaluation that measured them, not a path on the machine that ran it
    assert m.offsets.tolist() == [[0.1, -0.2], [0.3, 0.0]]
    assert m.source == "landsite evaluate: ours, sensor None, seeds 0-3"
    assert "measured on 2 touchdowns" in m.describe()
    with pytest.raises(InputError, match="no measured touchdown of strategy 'single-high'"):
        cal.measured_touchdowns(path, "single-high")
    (tmp_path / "bad.parquet").write_text("not parquet")
    with pytest.raises(FileFormatError, match="is not an evaluation's results.parquet"):
        cal.measured_touchdowns(tmp_path / "bad.parquet")


def _toml(data: dict) -> str:
    """A small TOML writer for the fragment's shapes (tables of numbers, lists and strings)."""
    def value(v):
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return json.dumps(v)

    lines = []

    def table(prefix, d):
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict)}
        if scalars:
            lines.append(f"[{prefix}]")
            lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", data)
    return "\n".join(lines) + "\n"


def test_the_site_model_is_monotone_and_never_above_what_its_sites_show():
    rng = np.random.default_rng(2)
    u = rng.uniform(-6, 0.95, 20000)
    p_true = 1 / (1 + np.exp(-(2.0 + 3.0 * u)))
    safe = (rng.random(u.size) < p_true).astype(float)
    bins, knots = cal.site_knots(u, safe, 3)
    k = np.asarray(knots)
    assert k[0].tolist() == [-8.0, 0.0] and np.all(np.diff(k[:, 0]) > 0) and np.all(np.diff(k[:, 1]) >= 0)
    for b, (_, q) in zip(bins, knots[1:], strict=True):
        assert b.sites >= cal.MIN_SITES and q <= b.upper
    # each knot is at most its own bin's lower bound, and than every bin's above it
    lows = [b.lower for b in bins]
    assert all(q <= min(lows[n:]) + 1e-6 for n, (_, q) in enumerate(knots[1:]))
    with pytest.raises(InputError, match="equal"):
        cal.site_knots(u[:3], safe[:2], 3)
    with pytest.raises(InputError, match="each site's city"):
        cal.site_knots(u, safe, 3, cities=np.zeros(3))


def test_a_bins_lower_bound_counts_cities_not_overlapping_sites():
    # GIVEN 20 cities of 600 sites each, all at one U, each city wholly safe or wholly unsafe (its
    # sites overlap and share its streets): 18 of 20 cities safe
    cities = np.repeat(np.arange(20), 600)
    safe = np.repeat((np.arange(20) >= 2).astype(float), 600)
    u = np.full(cities.size, 0.995)
    (alone,), _ = cal.site_knots(u, safe, 3)
    (bins,), knots = cal.site_knots(u, safe, 3, cities=cities)
    # THEN counted as 12,000 independent sites the bound is near 0.9 (the frequency) ...
    assert alone.frequency == pytest.approx(0.9) and alone.lower > 0.89
    # ... and counted by city, the bootstrap's 5% quantile is that of 18 safe cities in 20: far lower
    draws = np.random.default_rng(0).binomial(20, 0.9, 100000) / 20
    assert bins.lower == pytest.approx(np.quantile(draws, 0.05), abs=0.03) and bins.lower <= 0.8
    assert knots[-1][1] == pytest.approx(bins.lower, abs=1e-6)
    # AND the bootstrap is seeded: the same sites, the same bound
    assert cal.site_knots(u, safe, 3, cities=cities)[0][0].lower == bins.lower


def test_declared_probabilities_reach_the_risk_by_construction_and_one_failure_can_be_outweighed():
    cfg = load_config()
    g = SiteModel(cfg.mission.site_maps(3)[0])
    need = g.needed(1 - cfg.mission.risk)
    u = np.linspace(-8, 1, 2001)
    assert np.all(g.probability(u[u >= need]) >= 1 - cfg.mission.risk - 1e-12)
    assert np.all(g.probability(u[u < need - 1e-6]) < 1 - cfg.mission.risk)
    # a grass site whose cells succeeded at every level, but one cell failed its first trial, or its
    # trial at the confirm level: the evidence from the other views still declares it
    a, b = cfg.prior.table["grass"]
    rates = [lv.rates_of("grass") for lv in levels_of(cfg)]
    th, d, f = ([getattr(r, x) for r in rates] for x in ("theta", "hit", "false_alarm"))
    n = len(rates)
    clean = posterior(a, b, [1] * n, th, d, f).exceedance(cfg.mission.kappa)
    for one in ([0] + [1] * (n - 1), [1] * (n - 1) + [0]):
        e = posterior(a, b, one, th, d, f).exceedance(cfg.mission.kappa)
        assert e < clean
        assert g.probability(1 - 8 * (1 - clean) - (1 - e)) >= 1 - cfg.mission.risk
    # while a prior alone never is
    assert g.probability(1 - 9 * (1 - a / (a + b))) < 1 - cfg.mission.risk


def test_too_few_trials_is_an_error_naming_the_level_and_the_counts_and_writes_nothing(tmp_path, monkeypatch):
    # GIVEN calibration cities with almost no unsafe cells seen at the lowest level
    views, sites = _tables(known_fit(), np.random.default_rng(7), side=12)
    keep = ~((views["level"] == 2) & ~views["surface"])
    keep[np.flatnonzero((views["level"] == 2) & ~views["surface"])[:5]] = True
    thin = ViewTable({k: v[keep] for k, v in views.columns.items()}, ALTS)
    import landsite.experiments.calibration_data as collection

    def fake_collect(cfg, seed, sensor, region_m, delay_s=0.0, progress=None):
        m = thin["seed"] == seed
        return (ViewTable({k: v[m] for k, v in thin.columns.items()}, ALTS),
                {k: t.subset(t.seed == seed) for k, t in sites.items()})

    monkeypatch.setattr(collection, "collect_city", fake_collect)
    cfg = load_config(overrides={"mission": {"levels": list(ALTS)}, "city": {"size_m": 200.0},
                                 "flight": {"start_altitude": 120.0},
                                 "sensing": {"theta": 0.3, "hit": 0.9, "false_alarm": 0.1, "groups": {}}})
    out = tmp_path / "cal"
    with pytest.raises(InputError, match=r"at level 3 \(40 m\): \d+ on safe and [0-5] on unsafe cells, "
                                         r"at least 20"):
        cal.run_calibration(cfg, "oracle", [50000, 50001], out, region_m=20.0)
    assert not any((out / n).exists() for n in cal.CALIBRATION_FILES)
    with pytest.raises(InputError, match="seeds must be in"):
        cal.run_calibration(cfg, "oracle", [10, 11], tmp_path / "x")
    with pytest.raises(InputError, match="at least 2"):
        cal.run_calibration(cfg, "oracle", [50000], tmp_path / "y")


@pytest.mark.parametrize("edit, message", [
    ({"sensing": {"hit": 1.3}}, "sensing.hit value 1.3 is out of range"),
    ({"sensing": {"false_alarm": -0.1}}, "sensing.false_alarm value -0.1 is out of range"),
    ({"sensing": {"hit": 0.4, "false_alarm": 0.5}}, "false"),
    ({"mission": {"site_calibration": {"3": [[0.0, 0.5], [0.5, 0.4]]}}},
     "site_calibration\\[3\\]: P = .* must lie in \\[0, 1\\] and not decrease"),
    ({"mission": {"site_calibration": {"3": [[0.5, 0.5], [0.2, 0.9]]}}}, "must increase"),
    ({"mission": {"clear_calibration": {"5": [[0.5, 0.5], [0.2, 0.9]]}}},
     "clear_calibration\\[5\\]: U = .* must increase"),
    ({"mission": {"site_calibration": {"big": [[0.0, 0.0], [1.0, 1.0]]}}},
     "the key 'big' must be a site edge"),
    ({"mission": {"site_calibration": {"0": [[0.0, 0.0], [1.0, 1.0]]}}}, "site edge k must be at least 1"),
    ({"mission": {"declare_on": "cells"}}, "declare_on"),
])
def test_a_bad_fragment_is_refused_at_load(tmp_path, edit, message):
    data = tomllib.loads(CALIBRATION_FILE.read_text(encoding="utf-8"))
    for section, values in edit.items():
        data[section].update(values)
    if "sensing" in edit:
        data["sensing"]["groups"] = {}
    path = tmp_path / "bad.toml"
    path.write_text(_toml(data), encoding="utf-8")
    with pytest.raises(ConfigError, match=message):
        load_config(path)


def test_the_site_maps_are_chosen_by_the_site_size_and_a_size_without_one_is_refused():
    # GIVEN maps for 3 x 3 sites only
    cfg = load_config(overrides={"mission": {"site_calibration": {3: [[-8.0, 0.0], [1.0, 1.0]]},
                                             "clear_calibration": None}})
    assert cfg.mission.site_maps(3) == ([[-8.0, 0.0], [1.0, 1.0]], None)
    # WHEN the sites are 5 x 5 THEN the missing map is named, as is a missing clear map to declare on
    with pytest.raises(ConfigError, match="no map for the configuration's 5 x 5-cell sites \\(it has 3 "
                                          "x 3\\)"):
        cfg.mission.site_maps(5)
    with pytest.raises(ConfigError, match="needs mission.clear_calibration for the configuration's 3 x 3"):
        load_config(overrides={"mission": {"declare_on": "site", "clear_calibration": {5: [[0.0, 0.0],
                                                                                          [1.0, 1.0]]}}}
                    ).mission.site_maps(3)
    with pytest.raises(ConfigError, match="site_calibration is empty"):
        load_config(overrides={"mission": {"site_calibration": {}}})


def test_the_shipped_calibration_has_its_provenance():
    prov = json.loads(CALIBRATION_FILE.with_suffix(".json").read_text(encoding="utf-8"))
    from landsite.segmentation.segmenter import SHIPPED_WEIGHTS, read_sidecar

    assert prov["sensor"] == "bisenet" and prov["weights_sha256"] == read_sidecar(SHIPPED_WEIGHTS)["sha256"]
    cfg = load_config()
    assert prov["altitudes_m"] == cfg.mission.levels
    for k in SITE_SIZES:  # both maps of every site size, as fitted, and the check of g for direct sites
        size = prov["site_model"]["sizes"][str(k)]
        assert sum(b["sites"] for b in size["direct"]["bins"]) == sum(b["sites"] for b in size["bins"])
        footprint, clear = cfg.mission.site_maps(k)
        assert np.asarray(size["knots"]) == pytest.approx(np.asarray(footprint), abs=1e-5)
        assert np.asarray(size["clear"]["knots"]) == pytest.approx(np.asarray(clear), abs=1e-5)
    assert prov["site_model"]["touchdown"]["kind"] == "measured"
    for name, g in prov["groups"].items():
        rates = [lv.rates_of(g["labels"][0]) for lv in levels_of(cfg)]
        assert [r.hit for r in rates] == pytest.approx(g["hit"], abs=1e-5), name
        assert all(lo <= h <= hi for h, (lo, hi) in zip(g["hit"], g["hit_ci95"], strict=True))
    assert all(r["covered"] for rows in prov["recovery"].values() for r in rows) or \
        sum(r["covered"] for rows in prov["recovery"].values() for r in rows) >= 0.8 * sum(
            len(rows) for rows in prov["recovery"].values())
    for nm, p in prov["priors"].items():
        assert cfg.prior.table[nm] == pytest.approx(beta_prior(p["pi"]), rel=1e-4)


@pytest.mark.slow
def test_the_shipped_calibration_still_describes_the_shipped_bisenet_on_a_check_city():
    # GIVEN a calibration city the fit never saw, flown at every default level with the shipped net
    from landsite.experiments.calibration_data import collect_city

    cfg = load_config()
    views, _ = collect_city(cfg, 50999, "bisenet", region_m=60.0)
    cells = cal.cell_histories(views)
    site = np.isin(cells["label"], [BY_NAME[n].id for n in SITE_LABELS])
    h = cal._histories(cells, site, views.altitudes)
    # THEN on truly safe and on unsafe cells of each label, the shipped sensor model predicts the
    # success frequency at each level within 4 sigma (plus 0.05 for the spread between cities)
    table = success_given_truth(h, cal.config_fit(cfg))
    checked = 0
    for name, rows in table.items():
        for truth, level_rows in zip(("safe", "unsafe"), rows, strict=True):
            for lv, (obs, pred, n) in enumerate(level_rows):
                if n < 30:
                    continue
                sigma = np.sqrt(pred * (1 - pred) / n)
                assert abs(obs - pred) <= 4 * sigma + 0.05, (name, truth, lv, obs, pred, n)
                checked += 1
    assert checked >= 12
    # and its safe share per label lies within the shipped prior's 99.9% interval of a city's spread
    prov = json.loads(CALIBRATION_FILE.with_suffix(".json").read_text(encoding="utf-8"))
    for nm in SITE_LABELS:
        a, b = prov["priors"][nm]["city_beta"]
        sel = cells["steady"] & (cells["label"] == BY_NAME[nm].id)
        if sel.sum() >= 50:
            share = cells["safe"][sel].mean()
            lo, hi = stats.beta.ppf([0.0005, 0.9995], a, b)
            assert lo - 0.1 <= share <= hi + 0.1, (nm, share, lo, hi)


SIDEWALK, PLAZA, GRASS, ROAD = (BY_NAME[n].id for n in ("sidewalk", "plaza", "grass", "road"))
PAVEMENT = {"pavement": ("sidewalk", "plaza"), "grass": ("grass",)}


def table(rows: list[tuple[int, int, bool, bool, bool]], altitudes=(100.0, 40.0)) -> ViewTable:
    """A view table of (level, prior label, surface safe, outcome, best) rows."""
    cols = {k: np.zeros(len(rows), d) for k, d in VIEW_FIELDS.items()}
    for name, values in zip(("level", "prior_label", "surface", "outcome", "best"), zip(*rows, strict=True),
                            strict=True):
        cols[name][:] = values
    cols["cell"][:] = np.arange(len(rows))
    return ViewTable(cols, tuple(altitudes))


def test_trial_rates_count_best_views_by_group_level_and_truth():
    # GIVEN, at 100 m: 3 safe pavement trials (sidewalk and plaza alike), 2 succeeding; one unsafe
    # sidewalk trial that succeeds; a view that is not a trial; a safe grass trial that fails; a road
    # trial (in no group). At 40 m: one unsafe grass trial that fails.
    rows = [(0, SIDEWALK, True, True, True), (0, PLAZA, True, True, True), (0, SIDEWALK, True, False, True),
            (0, SIDEWALK, False, True, True), (0, SIDEWALK, True, True, False),
            (0, GRASS, True, False, True), (0, ROAD, True, True, True), (1, GRASS, False, False, True)]
    # WHEN the rates are taken
    r = trial_rates(table(rows), PAVEMENT)
    # THEN each trial counts once, in its group, level and truth
    assert r.groups == ("pavement", "grass") and r.altitudes == (100.0, 40.0)
    assert r.safe.tolist() == [[3, 0], [1, 0]] and r.safe_successes.tolist() == [[2, 0], [0, 0]]
    assert r.unsafe.tolist() == [[1, 0], [0, 1]] and r.unsafe_successes.tolist() == [[1, 0], [0, 0]]
    np.testing.assert_allclose(r.hit, [[2 / 3, np.nan], [0.0, np.nan]])
    np.testing.assert_allclose(r.false_alarm, [[1.0, np.nan], [np.nan, 0.0]])
    se_hit, se_fa = r.standard_errors()
    assert se_hit[0, 0] == pytest.approx(np.sqrt(2 / 9 / 3)) and se_fa[1, 1] == 0.0
    # and other groups can be asked for
    road = trial_rates(table(rows), {"road": ("road",)})
    assert trial_rates(table(rows)).groups == SITE_LABELS  # by default each site label alone
    assert road.safe.tolist() == [[1, 0]] and road.hit[0, 0] == 1.0


def test_trial_rates_refuse_unknown_or_no_groups():
    with pytest.raises(InputError, match="'lawn'"):
        trial_rates(table([(0, GRASS, True, True, True)]), {"grass": ("lawn",)})
    with pytest.raises(InputError, match="at least one group"):
        trial_rates(table([(0, GRASS, True, True, True)]), {})


def test_a_collected_city_judges_every_site_size_and_keeps_them(tmp_path, small_cfg):
    from landsite.errors import FileFormatError
    from landsite.experiments.calibration_data import (
        CITY_FORMAT,
        SITE_SIZES,
        collect_city,
        load_city,
        save_city,
    )

    # GIVEN a small calibration region flown with the oracle, its sites judged 8 s after the last view
    views, sites = collect_city(small_cfg, 50998, "oracle", region_m=40.0, delay_s=8.0)
    # THEN every site size has its table: a touchdown lattice and the cells' verdict per site
    assert sorted(sites) == list(SITE_SIZES)
    for k, t in sites.items():
        assert t.k == k and t.touchdown_safe.shape == (len(t), len(TOUCHDOWN_OFFSETS))
        assert t.clear.shape == (len(t),) and t.clear.dtype == bool
    three, five = sites[3], sites[5]
    assert 0 < len(five) < len(three) and three.clear.any()
    # AND a 5 x 5 site is clear exactly when the nine 3 x 3 sites that tile it are
    clear3 = {(i, j) for i, j, c in zip(three.i0, three.j0, three.clear, strict=True) if c}
    for i, j, c in zip(five.i0, five.j0, five.clear, strict=True):
        assert c == ({(i + a, j + b) for a in range(3) for b in range(3)} <= clear3)
    assert five.clear.any() and not five.clear.all()
    # AND the city's file gives back what was collected, with the delay
    save_city(tmp_path / "c.npz", views, sites, 8.0)
    v2, s2, delay = load_city(tmp_path / "c.npz")
    assert delay == 8.0 and sorted(s2) == sorted(sites) and v2.altitudes == views.altitudes
    for k in sites:
        for f in SiteTable.FIELDS:
            np.testing.assert_array_equal(getattr(s2[k], f), getattr(sites[k], f))
    # AND a file of another layout is refused in words that say what to do
    np.savez(tmp_path / "old.npz", altitudes=np.array(views.altitudes), **views.columns)
    with pytest.raises(FileFormatError, match=f"another version of landsite .format 1; this one reads "
                                              f"{CITY_FORMAT}.; delete it"):
        load_city(tmp_path / "old.npz")
