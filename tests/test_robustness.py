"""The prior map's degradations (landsite.world.prior_map, the ``prior_map`` section) and the
robustness tables (landsite.experiments.robustness, `landsite experiment robustness`).

Budget: about 20 s on two cores (hand-built worlds; the tables fly the omniscient floor on a 200 m
city, one mission per variant, and write the evaluation's plots).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from landsite.cli import main
from landsite.config import load_config, replace, required_clearance_margin
from landsite.errors import ConfigError, InputError
from landsite.experiments import robustness as rb
from landsite.grid import Grid
from landsite.labels import label_id
from landsite.mission.reachability import reachability
from landsite.prior import prior_table
from landsite.world.city import City, generate_city
from landsite.world.prior_map import (
    generalise_labels,
    majority_labels,
    operator_prior_map,
    prior_agreement,
    shift_layer,
)

TEX = 0.25
ROAD, SIDEWALK, PLAZA, GRASS = (label_id(n) for n in ("road", "sidewalk", "plaza", "grass"))
BUILDING, TREE, WATER = label_id("building"), label_id("tree"), label_id("water")


def m(metres: float) -> int:
    return round(metres / TEX)


def checker_city() -> City:
    """32 m x 32 m (cells of 2 m): labels and heights that differ from cell to cell, asymmetric."""
    n = m(32.0)
    i, j = np.meshgrid(np.arange(n) // 8, np.arange(n) // 8, indexing="ij")
    label = np.choose((i * 3 + j * 5) % 4, [ROAD, SIDEWALK, BUILDING, GRASS]).astype(np.uint8)
    height = np.where(label == BUILDING, 5.0 + i + 0.5 * j, 0.0).astype(np.float32)
    return City(Grid(0.0, 0.0, TEX, n, n), height, label, np.zeros((n, n, 3), np.uint8))


def cfg_with(**prior_map):
    return load_config(overrides={"prior_map": prior_map})


# ---- misregistration ------------------------------------------------------------------------------


def test_a_2_m_misregistration_moves_every_label_and_height_one_cell():
    # GIVEN a city whose cells all differ from their neighbours
    city = checker_city()
    base = operator_prior_map(city, cfg_with())
    # WHEN the map is misregistered 2 m east THEN each cell shows its western neighbour's content
    east = operator_prior_map(city, cfg_with(offset_x_m=2.0))
    assert np.array_equal(east.label[:, 1:], base.label[:, :-1])
    assert np.array_equal(east.height[:, 1:], base.height[:, :-1])
    assert np.array_equal(east.label[:, 0], base.label[:, 0])  # the edge is repeated
    # and 2 m south: each cell shows its northern neighbour's
    south = operator_prior_map(city, cfg_with(offset_y_m=-2.0))
    assert np.array_equal(south.label[:-1], base.label[1:])
    assert np.array_equal(south.height[:-1], base.height[1:])
    # a shift by a fraction of a cell moves the texels, and the majority follows (1 m: half a cell)
    half = operator_prior_map(city, cfg_with(offset_x_m=1.0))
    assert not np.array_equal(half.label, base.label) and not np.array_equal(half.label, east.label)
    assert 0.0 < prior_agreement(city, east) < 0.5 and prior_agreement(city, base) == 1.0


def test_shift_layer_moves_content_and_repeats_edges():
    a = np.arange(12).reshape(3, 4)
    assert shift_layer(a, 0, 0).tolist() == a.tolist()
    assert shift_layer(a, 1, 0).tolist() == [[0, 1, 2, 3], [0, 1, 2, 3], [4, 5, 6, 7]]
    assert shift_layer(a, 0, -1).tolist() == [[1, 2, 3, 3], [5, 6, 7, 7], [9, 10, 11, 11]]


# ---- generalisation -------------------------------------------------------------------------------


def park_city() -> City:
    """64 m x 64 m of park grass with features of known size."""
    n = m(64.0)
    label = np.full((n, n), GRASS, np.uint8)
    height = np.zeros((n, n), np.float32)
    label[:, m(4.0):m(6.0)] = SIDEWALK                    # a 2 m path (narrow: goes)
    label[:, m(10.0):m(14.0)] = SIDEWALK                  # a 4 m path (kept)
    label[m(40.0):m(43.0), m(20.0):m(23.0)] = WATER       # a 3 x 3 m pool (small: goes)
    label[m(20.0):m(45.0), m(30.0):m(50.0)] = WATER       # a 25 x 20 m pond (kept)
    label[m(2.0):m(4.0), m(20.0):m(22.0)] = BUILDING      # a 2 x 2 m kiosk building (kept: not open ground)
    height[m(2.0):m(4.0), m(20.0):m(22.0)] = 3.0
    label[m(20.0):m(64.0), m(54.0):m(57.5)] = SIDEWALK    # a 3.5 m path under a tree canopy
    label[m(55.0):m(58.0), m(53.0):m(56.0)] = TREE        # ... covering most of its width
    return City(Grid(0.0, 0.0, TEX, n, n), height, label, np.zeros((n, n, 3), np.uint8))


def test_generalisation_removes_small_open_ground_and_keeps_the_rest():
    city = park_city()
    out = generalise_labels(city.label, TEX, 3.0, 100.0)
    # the narrow path and the small pool are absorbed by the grass around them
    assert (out[:, m(4.0):m(6.0)] == GRASS).all()
    assert (out[m(40.0):m(43.0), m(20.0):m(23.0)] == GRASS).all()
    # the wide path, the pond, the building and the tree stay exactly as they were
    for box in (np.s_[:, m(10.0):m(14.0)], np.s_[m(20.0):m(45.0), m(30.0):m(50.0)],
                np.s_[m(2.0):m(4.0), m(20.0):m(22.0)], np.s_[m(55.0):m(58.0), m(53.0):m(56.0)]):
        assert np.array_equal(out[box], city.label[box])
    # the path under the canopy is still a 3.5 m path: trees do not cut the ground beneath them
    assert np.array_equal(out[m(20.0):, m(54.0):m(57.5)], city.label[m(20.0):, m(54.0):m(57.5)])
    # and nothing else changed
    changed = out != city.label
    assert changed.sum() == m(64.0) * m(2.0) + m(3.0) ** 2


def test_generalisation_thresholds_and_its_prior_map():
    city = park_city()
    # nothing asked, nothing changed; a width test alone keeps the small pool; an area alone the path
    assert np.array_equal(generalise_labels(city.label, TEX, 0.0, 0.0), city.label)
    assert (generalise_labels(city.label, TEX, 3.0, 0.0)[m(40.0):m(43.0), m(20.0):m(23.0)] == WATER).all()
    assert (generalise_labels(city.label, TEX, 0.0, 100.0)[:, m(4.0):m(6.0)] == SIDEWALK).all()
    # the operator's map of the generalised city: the narrow path's cells are grass now
    base = operator_prior_map(city, cfg_with())
    gen = operator_prior_map(city, cfg_with(generalise_width_m=3.0, generalise_area_m2=100.0))
    assert (base.label[:, 2] == SIDEWALK).all() and (gen.label[:, 2] == GRASS).all()
    assert np.array_equal(gen.height, base.height)  # the DSM is not generalised
    assert prior_agreement(city, gen) < prior_agreement(city, base) == 1.0


def test_default_prior_map_is_bit_identical_to_the_plain_reduction():
    # GIVEN a generated city WHEN the map is made under the default configuration
    cfg = load_config(overrides={"city": {"size_m": 200.0}})
    city = generate_city(7, cfg)
    pm = operator_prior_map(city, cfg)
    # THEN it is the plain majority of the operator's labels and the tallest static texel, as before
    assert np.array_equal(pm.label, majority_labels(city.prior_label, 8))
    hidden = np.isin(city.label, [label_id(n) for n in ("vehicle", "street_furniture", "person")])
    for _, r0, r1, c0, c1 in city.changes:
        hidden[r0:r1, c0:c1] = True
    ref = np.where(hidden, 0, city.height).reshape(100, 8, 100, 8).max(axis=(1, 3))
    assert np.array_equal(pm.height, ref) and pm.height.dtype == np.float32
    # and the same with no configuration at all
    bare = operator_prior_map(city)
    assert np.array_equal(bare.label, pm.label) and np.array_equal(bare.height, pm.height)
    assert 0.97 < prior_agreement(city, pm) < 1.0


@pytest.mark.parametrize(("over", "message"), [
    ({"offset_x_m": 200.0}, "prior_map.offset_x_m = 200.0 is out of range"),
    ({"generalise_width_m": -1.0}, "prior_map.generalise_width_m = -1.0 is out of range"),
    ({"generalise_area_m2": -5.0}, "prior_map.generalise_area_m2 = -5.0 is out of range"),
    ({"scale": 2.0}, "unknown key 'prior_map.scale'"),
])
def test_bad_prior_map_settings_are_refused(over, message):
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        cfg_with(**over)


def test_prior_agreement_needs_the_city_grid():
    city = checker_city()
    pm = operator_prior_map(city, cfg_with())
    from landsite.prior import PriorMap

    with pytest.raises(InputError, match="coarsening"):
        prior_agreement(city, PriorMap(Grid(2.0, 0.0, 2.0, 16, 16), pm.label, pm.height))


# ---- the variants ---------------------------------------------------------------------------------


def test_doubled_navigation_noise_needs_a_wider_margin_and_the_variant_gives_it():
    cfg = load_config()
    fl = cfg.flight
    doubled = {"gnss_sigma": 2 * fl.gnss_sigma, "gnss_sigma_vertical": 2 * fl.gnss_sigma_vertical,
               "attitude_sigma_deg": 2 * fl.attitude_sigma_deg}
    # doubling the noise alone is refused: the default margin no longer covers 2 sigma
    with pytest.raises(ConfigError, match="below 2 sigma"):
        replace(cfg, flight=doubled)
    vcfg, notes = rb.variant_config("nav-noise-x2", cfg)
    need = required_clearance_margin(vcfg.flight, vcfg.mission)
    assert vcfg.flight.gnss_sigma == 2.0 and vcfg.flight.attitude_sigma_deg == pytest.approx(0.6)
    assert need - 1e-9 <= vcfg.mission.clearance_margin < need + 0.01
    # 2 sigma at the 25 m confirm level: 2 hypot(2 m, 25 m tan 0.6 deg) = 4.034 m, rounded up to the cm
    assert vcfg.mission.levels[-1] == 25.0
    assert need == pytest.approx(2.0 * math.hypot(2.0, 25.0 * math.tan(math.radians(0.6))))
    assert notes and "raised from 2.2 m to 4.04 m" in notes[0]
    # without navigation noise nothing needs raising, and the note says the variant is void
    quiet, notes = rb.variant_config("nav-noise-x2", replace(cfg, flight={"navigation_noise": False}))
    assert quiet.mission.clearance_margin == cfg.mission.clearance_margin and "off" in notes[0]


def test_each_variant_changes_what_it_says():
    cfg = load_config()
    assert rb.variant_config("baseline", cfg) == (cfg, [])
    assert rb.variant_config("stale-0.30", cfg)[0].city.stale_share == 0.30
    assert rb.variant_config("misregistered-2m", cfg)[0].prior_map.offset_x_m == 2.0
    gen = rb.variant_config("generalised", cfg)[0].prior_map
    assert (gen.generalise_width_m, gen.generalise_area_m2) == (3.0, 400.0)
    crowd = rb.variant_config("pedestrians-x3", cfg)[0].city
    assert crowd.people_per_1000m2 == 3 * cfg.city.people_per_1000m2
    with pytest.raises(InputError, match="unknown variant 'fog'"):
        rb.variant_config("fog", cfg)
    assert rb.check_variants("pedestrians-x3, baseline") == ["baseline", "pedestrians-x3"]
    with pytest.raises(InputError, match="at least one"):
        rb.check_variants(" , ")


# ---- the tables -----------------------------------------------------------------------------------


def test_robustness_writes_one_row_per_variant_and_strategy(tmp_path):
    # GIVEN four variants, the omniscient floor, one 200 m mission each
    cfg = load_config(overrides={"city": {"size_m": 200.0}})
    out = tmp_path / "rob"
    events = []
    names = ["baseline", "stale-0.03", "misregistered-2m", "nav-noise-x2"]
    doc = rb.robustness(cfg, out, strategies="omniscient", runs=1, seed_start=3, sensor="oracle",
                        variants=",".join(reversed(names)), workers=0,
                        progress=lambda e, info: events.append((e, info)))
    # THEN the table has a row per variant (in the table's order), with its prior agreement
    md = (out / "robustness.md").read_text()
    assert json.loads((out / "robustness.json").read_text()) == doc
    assert [v["name"] for v in doc["variants"]] == names
    for name in names:
        assert f"| {name} | omniscient | 1 |" in md
    by = {v["name"]: v for v in doc["variants"]}
    # stale-0.03 is the baseline's configuration: flown once, marked so
    assert by["stale-0.03"]["same_as"] == "baseline" and not (out / "stale-0.03").exists()
    assert "same configuration as baseline" in md
    for name in ("baseline", "misregistered-2m", "nav-noise-x2"):
        assert (out / name / "results.parquet").exists(), name
    agree = {n: by[n]["prior_agreement"]["mean"] for n in names}
    assert agree["baseline"] > 0.97 and agree["misregistered-2m"] < agree["baseline"] - 0.05
    assert agree["nav-noise-x2"] == agree["baseline"]
    assert "raised from 2.2 m" in md
    assert [e for e, _ in events].count("variant") == len(names)
    # WHEN it is run again into the same folder THEN it is refused unless resumed
    with pytest.raises(InputError, match="not empty"):
        rb.robustness(cfg, out, strategies="omniscient", runs=1, seed_start=3, sensor="oracle", workers=0)
    again = rb.robustness(cfg, out, strategies="omniscient", runs=1, seed_start=3, sensor="oracle",
                          workers=0, resume=True, variants="baseline")
    assert [v["name"] for v in again["variants"]] == ["baseline"]
    assert again["variants"][0]["strategies"] == by["baseline"]["strategies"]


def test_a_variant_the_configuration_refuses_is_reported_not_flown(tmp_path):
    # GIVEN the descent: doubled navigation noise needs a 4.04 m margin, so 5 x 5-cell sites instead of
    # 3 x 3, whose best probability of a safe touchdown is lower; and a risk between the two (the site
    # map is the union bound itself here: the shipped one caps both sites at its top knot)
    base = load_config(overrides={"city": {"size_m": 200.0},
                                  "mission": {"site_calibration": {k: [[0, 0], [1, 1]] for k in (3, 5)}}})
    best = {}
    for name in ("baseline", "nav-noise-x2"):
        vcfg = rb.variant_config(name, base)[0]
        best[name] = reachability(vcfg, prior_table(vcfg.prior.table)).best.best_site_probability
    wide, narrow = best["nav-noise-x2"], best["baseline"]
    assert wide < narrow
    risk = round(1.0 - (wide + narrow) / 2.0, 6)
    assert wide < 1.0 - risk < narrow
    cfg = replace(base, mission={"risk": risk})
    plans, notes, refused = rb.plan_variants(cfg, ["baseline", "nav-noise-x2"], "ours", 1, 0, "oracle")
    # THEN the variant is refused by the reachability check, with the reason, its margin note kept,
    # and the baseline planned
    assert set(plans) == {"baseline"} and set(refused) == {"nav-noise-x2"}
    assert f"mission.risk = {risk:g} cannot be met" in refused["nav-noise-x2"]
    assert "5 x 5" in refused["nav-noise-x2"]
    assert "raised from 2.2 m" in notes["nav-noise-x2"][0]
    # and when every variant is refused, nothing is planned: the refusal is raised
    with pytest.raises(ConfigError, match="cannot be met"):
        rb.plan_variants(cfg, ["nav-noise-x2"], "ours", 1, 0, "oracle")
    with pytest.raises(ConfigError, match="cannot be met"):
        rb.robustness(cfg, tmp_path / "rob", strategies="ours", runs=1, seed_start=0, sensor="oracle",
                      variants="nav-noise-x2")
    assert not (tmp_path / "rob").exists()
    # its row says so
    doc = {"strategies": ["ours"], "runs": 1, "seed_start": 0, "sensor": "oracle", "city_size_m": 200.0,
           "variants": [{"name": "nav-noise-x2", "summary": "", "notes": notes["nav-noise-x2"],
                         "same_as": None, "refused": refused["nav-noise-x2"], "strategies": []}]}
    assert "| nav-noise-x2 | - | 0 | - | - | - | - | - | - | mission.clearance_margin raised" in \
        rb.robustness_markdown(doc)


def test_table_rows_from_summaries():
    from landsite.experiments.summary import COLUMNS, summarise

    base = {**dict.fromkeys(COLUMNS), "sensor": "oracle", "belief": "gbd", "site_cells_safe": 9,
            "site_cells": 9, "declared_score": 0.99, "declared_time_s": 100.0, "path_m": 500.0,
            "energy_j": 1e5, "frames": 30, "distance_to_destination_m": 10.0, "compute_s": 3.0}
    rows = [{**base, "strategy": "ours", "seed": 1, "outcome": "landed", "touchdown_safe": True,
             "site_truly_safe": True, "flight_time_s": 200.0},
            {**base, "strategy": "ours", "seed": 2, "outcome": "landed", "touchdown_safe": False,
             "site_truly_safe": False, "flight_time_s": 300.0},
            {**base, "strategy": "ours", "seed": 3, "outcome": "no_site", "touchdown_safe": None,
             "site_truly_safe": None, "flight_time_s": 900.0}]
    (r,) = rb.summary_rows(summarise(rows), 0.95)
    assert r["landed_safe"] == pytest.approx(1 / 3) and r["landed_unsafe"] == pytest.approx(1 / 3)
    assert r["false_accept_rate"] == 0.5 and r["time_median_s"] == 250.0 and r["prior_agreement"] == 0.95
    doc = {"strategies": ["ours"], "runs": 3, "seed_start": 1, "sensor": "oracle", "city_size_m": 1000.0,
           "variants": [{"name": "baseline", "summary": "as given", "notes": [], "same_as": None,
                         "refused": None, "strategies": [r]}]}
    md = rb.robustness_markdown(doc)
    # the unsafe rate is over the 2 declared sites (1 unsafe), not the 3 missions
    assert r["unsafe_rate"] == 0.5
    assert "| baseline | ours | 3 | 33.3% | 50.0% (" in md and "50.0% (1/2) | 250 s | 95.00% |" in md


def test_cli_robustness_refuses_bad_input_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "rob"
    rc = main(["experiment", "robustness", "--strategies", "omniscient", "--runs", "1", "--seed-start", "0",
               "--sensor", "oracle", "--variants", "baseline,fog", "--out", str(out)])
    assert rc == 2 and "unknown variant 'fog'" in capsys.readouterr().err and not out.exists()
    rc = main(["experiment", "robustness", "--strategies", "nope", "--runs", "1", "--seed-start", "0",
               "--sensor", "oracle", "--out", str(out)])
    assert rc == 2 and "unknown strategy 'nope'" in capsys.readouterr().err and not out.exists()
