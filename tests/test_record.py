"""The mission record (landsite.mission.record): one shape for every strategy's mission.json."""

from __future__ import annotations

import numpy as np
import pytest

from landsite.app.fly import fly_mission
from landsite.config import load_config
from landsite.errors import InputError
from landsite.mission.record import FLIGHT_KEYS, MissionRecord, compute_times, flight_totals, plain_json

COMMON = ["outcome", "seed", "sensor", "weights_sha256", "belief", "config_digest", "site", "site_safe",
          "touchdown", "destination", "error", "decisions", "flight", "compute_s"]


def _record(**kw) -> MissionRecord:
    base = {"outcome": "landed", "seed": 1, "sensor": "oracle", "config_digest": "ab",
            "destination": (1.0, 2.0), "flight": flight_totals((10.0, 20.0, 300.0), 2),
            "compute_s": compute_times({"plan": 0.25, "segment": 0.5}), "trajectory": []}
    return MissionRecord(**{**base, **kw})


def test_the_record_is_plain_json_with_the_common_fields_first_and_the_trajectory_last():
    r = _record(site={"x": np.float64(3.5), "cells": np.array([[1, 2]])}, details={"batches": [np.int64(4)]})
    j = r.as_json()
    assert list(j)[:len(COMMON)] == COMMON and list(j)[-2:] == ["batches", "trajectory"]
    assert j["site"] == {"x": 3.5, "cells": [[1, 2]]} and type(j["site"]["x"]) is float
    assert j["batches"] == [4] and type(j["batches"][0]) is int
    assert j["site_safe"] is None  # the evaluator's verdict comes later
    assert j["compute_s"] == {"plan": 0.25, "segment": 0.5, "total": 0.75}
    assert j["flight"] == {"time_s": 10.0, "path_length_m": 20.0, "energy_j": 300.0, "frames": 2}
    assert plain_json({"a": float("nan"), "b": (np.bool_(True), np.inf)}) == {"a": None, "b": [True, None]}


@pytest.mark.parametrize(("change", "message"), [
    ({"outcome": ""}, "outcome must be a state's name"),
    ({"seed": -1}, "seed must be an integer >= 0, got -1"),
    ({"seed": True}, "seed must be an integer"),
    ({"flight": {"time_s": 1.0}}, "missing path_length_m, energy_j, frames"),
    ({"compute_s": {"plan": 1.0}}, "missing total"),
    ({"destination": (1.0,)}, r"destination is \(x, y\) m"),
    ({"details": {"site": 1, "trajectory": 2}}, "details repeat its fields: site, trajectory"),
])
def test_a_bad_record_is_refused_naming_what(change, message):
    with pytest.raises(InputError, match=message):
        _record(**change)


def test_every_strategy_writes_the_same_record_shape():
    # GIVEN a small city WHEN the descent, PX4's planner and the floor each fly it
    cfg = load_config(overrides={"city": {"size_m": 120.0}, "flight": {"navigation_noise": False}})
    records = {s: fly_mission(cfg, 5, sensor="oracle", strategy=s)
               for s in ("ours", "geometric", "omniscient")}
    # THEN each record starts with the same fields in the same order, and their flight the same keys
    for name, rec in records.items():
        assert list(rec)[:len(COMMON)] == COMMON, name
        assert set(FLIGHT_KEYS) <= set(rec["flight"]) and "total" in rec["compute_s"], name
        assert rec["seed"] == 5 and rec["config_digest"] == records["ours"]["config_digest"], name
    assert records["ours"]["batches"] and "batches" not in records["geometric"]
    assert [records[s]["sensor"] for s in records] == ["oracle", "depth", "truth"]
