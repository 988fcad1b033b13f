"""The risk trade-off (landsite.experiments.tradeoff, `landsite experiment tradeoff`).

Budget: about 25 s on two cores (the descent and the floor on a 300 m oracle city, one mission at
each of two points, the other two refused).
"""

from __future__ import annotations

import json

import pytest

from landsite.cli import main
from landsite.config import load_config
from landsite.errors import InputError
from landsite.experiments import tradeoff as td
from landsite.experiments.summary import read_parquet


def test_the_points_are_every_pair_and_a_bad_one_is_named():
    assert td.check_points("0.02, 0.01", "footprint,site") == [
        ("footprint", 0.01), ("footprint", 0.02), ("site", 0.01), ("site", 0.02)]
    assert td.point_name("site", 0.2) == "site-0.2"
    for risks, declare_on, message in (
            ("0.01,1.5", "footprint", "--risks: each risk must be in \\(0, 1\\), got '1.5'"),
            ("0.01,x", "footprint", "--risks: 'x' is not a number"),
            ("0.01,0.01", "footprint", "distinct values"),
            ("0.01", "footprint,cells", "--declare-on: 'cells' is not one of")):
        with pytest.raises(InputError, match=message):
            td.check_points(risks, declare_on)


def test_the_tradeoff_flies_each_point_it_can_and_names_why_not_the_others(tmp_path, capsys):
    # GIVEN the descent on one small city, at two risks, declaring on either number
    cfg = load_config(overrides={"city": {"size_m": 300.0}})
    out = tmp_path / "td"
    events = []
    doc = td.tradeoff(cfg, out, strategies="ours", runs=1, seed_start=5, sensor="oracle", risks="0.01,0.3",
                      declare_on="footprint,site", workers=0,
                      progress=lambda e, info: events.append((e, info)))
    by = {p["name"]: p for p in doc["points"]}
    # THEN a point no configuration can meet is refused with its reason and not flown: the
    # footprint at 0.3 is met by a prior alone, P(site clear) cannot reach 0.99
    assert list(by) == ["footprint-0.01", "footprint-0.3", "site-0.01", "site-0.3"]
    assert "met by a prior alone" in by["footprint-0.3"]["refused"]
    assert "P(site clear)" in by["site-0.01"]["refused"] and "< 0.99" in by["site-0.01"]["refused"]
    assert not (out / "footprint-0.3").exists() and not (out / "site-0.01").exists()
    # AND each flown point declared on its own number, at its own risk
    for name, column, least in (("footprint-0.01", "declared_footprint_p", 0.99),
                                ("site-0.3", "declared_clear_p", 0.7)):
        (row,) = [r for r in read_parquet(out / name / "results.parquet") if r["strategy"] == "ours"]
        assert row[column] >= least, name
        (s,) = by[name]["strategies"]
        assert s["strategy"] == "ours" and s["declared"] == 1 and s["time_median_s"] == row["flight_time_s"]
        assert s["not_clear"] == int(row["site_cells_safe_touchdown"] != row["site_cells"])
    # AND the files are the document, its table and its plot
    assert json.loads((out / "tradeoff.json").read_text()) == doc
    md = (out / "tradeoff.md").read_text()
    assert "| footprint | 0.01 | ours | 1 |" in md and "| site | 0.01 | refused: " in md
    assert (out / "tradeoff.png").stat().st_size > 0
    assert [i["name"] for e, i in events if e == "point"] == list(by)
    # AND a second run continues: nothing is flown again
    again = []
    assert td.tradeoff(cfg, out, strategies="ours", runs=1, seed_start=5, sensor="oracle", risks="0.01,0.3",
                       declare_on="footprint,site", workers=0, resume=True,
                       progress=lambda e, info: again.append((e, info)))["points"] == doc["points"]
    assert not [i for e, i in again if e == "mission" and i["row"] is not None]
    # AND without --resume a folder that holds a trade-off is refused
    with pytest.raises(InputError, match="is not empty"):
        td.tradeoff(cfg, out, strategies="ours", runs=1, seed_start=5, sensor="oracle", risks="0.01",
                    declare_on="footprint", workers=0)
    # AND the command line reaches it: a bad risk is one line naming it
    assert main(["experiment", "tradeoff", "--risks", "2", "--strategies", "ours", "--runs", "1",
                 "--seed-start", "5", "--sensor", "oracle", "--out", str(tmp_path / "x")]) == 2
    assert "--risks: each risk must be in (0, 1), got '2'" in capsys.readouterr().err
