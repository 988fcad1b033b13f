"""The drone waits for its own computer (landsite.mission.latency, flight.processing_latency_s).

Budget: a few seconds (one hand-built 100 m world flown three ways).
"""

from __future__ import annotations

import pytest

from landsite.app.strategies import computer_of
from landsite.app.verdict import judge
from landsite.config import load_config
from landsite.errors import ConfigError, InputError
from landsite.mission.latency import ComputerClock, flight_fields
from landsite.mission.run import Mission
from landsite.segmentation.oracle import OracleSegmenter
from landsite.sim.embedded import EmbeddedSimulator
from worlds import CLEAN_ORACLE, two_plaza_world

WORLD = {"flight": {"navigation_noise": False}, "mission": {"destination_x": 36.0, "destination_y": 48.0},
         "oracle": dict(CLEAN_ORACLE)}


def test_frames_queue_on_the_computer_and_a_decision_waits_for_the_last():
    hovered = []
    c = ComputerClock(1.5, hovered.append)
    # GIVEN captures at 0, 1 and 2 s: the computer takes them one after the other
    for t in (0.0, 1.0, 2.0):
        c.captured(t)
    assert c.busy_until == pytest.approx(4.5) and c.pending(2.5) == pytest.approx(2.0)
    # WHEN the decision needs them at 2.5 s THEN the drone hovers 2 s, and nothing more after that
    waited, _ = c.wait(2.5)
    assert waited == pytest.approx(2.0) and hovered == [pytest.approx(2.0)]
    assert c.wait(4.5) == (0.0, None) and hovered == [pytest.approx(2.0)]
    # a frame taken after the computer went idle starts at its capture
    c.captured(10.0)
    assert c.busy_until == pytest.approx(11.5) and c.computing_s == pytest.approx(6.0)
    assert flight_fields(c) == {"processing_latency_s": 1.5, "computing_s": 6.0, "waited_s": 2.0}
    assert flight_fields(None) == {}
    saved = c.state()
    again = ComputerClock(1.5, hovered.append)
    again.restore(saved)
    assert again.state() == saved
    for bad in ({"busy_until": -1.0, "computing_s": 0.0, "waited_s": 0.0}, {"busy_until": 1.0}):
        with pytest.raises(InputError, match="computer clock"):
            again.restore(bad)
    with pytest.raises(InputError, match="must be a finite number >= 0 s, got -0.1"):
        ComputerClock(-0.1, hovered.append)


def _fly(latency: float) -> dict:
    cfg = load_config(overrides={**WORLD, "flight": {**WORLD["flight"], "processing_latency_s": latency}})
    sim = EmbeddedSimulator(cfg, 0, city=two_plaza_world())
    mission = Mission(cfg, sim, OracleSegmenter(sim, cfg, seed=0), seed=0, computer=computer_of(sim, cfg))
    return judge(sim, mission.run())


def test_every_batch_waits_for_its_frames_and_the_survey_hides_most_of_it():
    free, slow = _fly(0.0), _fly(2.0)
    # GIVEN no latency THEN nothing is charged, and the record says nothing of it
    assert "waited_s" not in free["flight"] and all("waited_s" not in p for p in free["phases"])
    # GIVEN 2 s a frame THEN each batch waited for its frames: a batch of one capture (the confirm)
    # its whole latency, a batch of several less than its computing (flying hid the rest)
    assert slow["outcome"] == "landed" and slow["site_safe"] is True
    batches = [p for p in slow["phases"] if "batch" in p]
    assert batches and all(p["computing_s"] == pytest.approx(2.0 * n) for p, n in zip(
        batches, [b["frames"] for b in slow["batches"] if "time_end_s" in b], strict=True))
    confirm = [p for p in batches if p["phase"].startswith("confirm")]
    assert confirm and all(p["waited_s"] == pytest.approx(2.0) for p in confirm)
    assert any(p["computing_s"] > p["waited_s"] for p in batches)
    fl = slow["flight"]
    assert fl["waited_s"] == pytest.approx(sum(p["waited_s"] for p in batches))
    assert fl["time_s"] > free["flight"]["time_s"] and 0 < fl["waited_s"] < fl["computing_s"]
    # the waits are in the command log as hovers (a resumed mission replays them)
    assert fl["processing_latency_s"] == 2.0


def test_worlds_whose_clock_runs_by_itself_are_not_charged():
    cfg = load_config()
    assert computer_of(object(), cfg) is None
    assert computer_of(object(), load_config(overrides={"flight": {"processing_latency_s": 0.0}})) is None
    with pytest.raises(ConfigError, match=r"flight.processing_latency_s = -1.0 is out of range: allowed "
                                          r"\[0, 60\] s"):
        load_config(overrides={"flight": {"processing_latency_s": -1.0}})
