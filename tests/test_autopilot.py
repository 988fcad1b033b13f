"""Flying through an autopilot over MAVLink (landsite.sim.mavlink, landsite.sim.autopilot) against the
simulated PX4 and ArduPilot of ``tests/autopilot_sim.py``, on UDP ports of 127.0.0.1.

A mission over the plaza world (``airsim_fake.plaza_world``, the embedded simulator playing the
camera and the truth) takes a few seconds of wall time: the simulated autopilots fly fast.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from airsim_fake import plaza_world
from autopilot_sim import PX4_HOLD, PX4_OFFBOARD, SimAutopilot
from landsite.app.parts import make_segmenter
from landsite.config import load_config
from landsite.errors import ConnectionLostError, SimulatorError
from landsite.mission.events import Ended, Landing
from landsite.mission.run import Mission
from landsite.sim.autopilot import AutopilotSimulator
from landsite.sim.embedded import EmbeddedSimulator
from landsite.sim.mavlink import DIALECTS
from worlds import CLEAN_ORACLE

#: The autopilot's local NED origin in the plaza world, and where it starts (not the mission's start).
ORIGIN = {"origin_x": 20.0, "origin_y": 40.0, "origin_z": 0.0}
START_NED = (4.0, -3.0, -90.0)


def _cfg(**mavlink):
    return load_config(overrides={"flight": {"navigation_noise": False}, "oracle": CLEAN_ORACLE,
                                  "mission": {"destination_x": 22.0, "destination_y": 42.0},
                                  "mavlink": {**ORIGIN, "rate_hz": 20.0, "connect_timeout_s": 5.0,
                                              "leg_timeout_s": 30.0, **mavlink}})


def _fly(kind: str, *, sever=None, **mavlink):
    """A mission through the simulated ``kind`` autopilot; returns (record, sim, autopilot, events)."""
    autopilot = SimAutopilot(kind, START_NED)
    cfg = _cfg(connection=f"udpout:127.0.0.1:{autopilot.port}", **mavlink)
    world = EmbeddedSimulator(cfg, 0, city=plaza_world(), truth_at_capture=True)
    sim = AutopilotSimulator(cfg, world)
    events = []
    try:
        sim.reset(0)
        if sever is not None:
            autopilot.sever(*sever)
        mission = Mission(cfg, sim, make_segmenter("oracle", sim, cfg, 0), seed=0, sensor="oracle",
                          progress=lambda e: (events.append(e), sim.listen(e)))
        record = mission.run()
    finally:
        sim.close()
        autopilot.close()
    return record, sim, autopilot, events


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_a_mission_flies_through_the_autopilot_and_lands_on_the_declared_site(kind):
    record, sim, ap, events = _fly(kind)
    # THEN the mission lands where it declared, and so does the autopilot, by its precision landing
    assert record["outcome"] == "landed"
    site = record["site"]
    assert math.hypot(sim.touchdown[0] - site["x"], sim.touchdown[1] - site["y"]) < 0.3
    assert ap.landed == mav.MAV_LANDED_STATE_ON_GROUND and sim.link.dialect.name == kind
    # AND it flew through the autopilot: offboard control taken once, every leg flown by it
    assert [why for _, why in ap.log if why.startswith("commanded")] == [
        f"commanded: mode {m0} -> {m1}" for m0, m1 in
        ([(PX4_HOLD, PX4_OFFBOARD), (PX4_OFFBOARD, DIALECTS["px4"].land[0])] if kind == "px4" else
         [(5, 4), (4, 9)])]
    # no setpoint refused (ArduPilot ignores those streamed before GUIDED, which PX4 needs first, and
    # those until the landing command's acknowledgement)
    guided, land = (t for t, why in ap.log if why.startswith("commanded"))
    assert all(t < guided or t >= land for t in ap.refused.pop("setpoint outside GUIDED", []))
    assert not ap.refused
    # streamed at the configured rate, never stale by the autopilot's own offboard-loss timeout (a
    # wall-clock gap in this one process can also be the simulated autopilot's thread waiting)
    assert np.median(np.diff(ap.setpoint_times)) < 0.15 and len(ap.setpoint_times) > 40
    assert not ap.failsafes
    # AND every LANDING_TARGET was taken, from the declaration until the touchdown, never stale
    assert ap.targets["refused"] == 0 and ap.targets["lost"] == 0 and not ap.texts
    declared = next(n for n, e in enumerate(events) if isinstance(e, Landing))
    assert declared < next(n for n, e in enumerate(events) if isinstance(e, Ended))
    touchdown = next(t for t, why in ap.log if why.startswith("touchdown"))
    times = np.array(ap.targets["times"])
    assert times[-1] >= touchdown - 0.2 and np.median(np.diff(times)) < 0.15
    assert sim.link.sent["LANDING_TARGET"] >= ap.targets["accepted"] > 10
    # beside each target, the site's two probabilities by name
    assert sim.link.sent["NAMED_VALUE_FLOAT"] == 2 * sim.link.sent["LANDING_TARGET"]
    site = next(e for e in events if isinstance(e, Landing))
    assert ap.named == pytest.approx({"LS_FOOT_P": site.p_footprint, "LS_CLEAR_P": site.p_clear}, abs=1e-6)


def test_the_autopilots_refuse_what_their_sources_refuse():
    # a target in PX4's frame is ArduPilot's "Plnd: Frame not supported", and the reverse
    lt = {k: DIALECTS[k].landing_target(np.array([3.0, 4.0, 0.0]), np.array([0.0, 0.0, -20.0]), 0.0)
          for k in DIALECTS}
    assert lt["px4"][0] == mav.MAV_FRAME_LOCAL_NED and lt["px4"][4:] == (3.0, 4.0, 0.0)
    fwd, right, down = lt["ardupilot"][4:]
    assert lt["ardupilot"][0] == mav.MAV_FRAME_BODY_FRD
    assert (fwd, right, down) == pytest.approx((3.0, 4.0, 20.0))
    assert lt["ardupilot"][3] == pytest.approx(math.sqrt(9 + 16 + 400))
    # heading east, the site north-east is ahead-left: forward 4, right -3
    assert DIALECTS["ardupilot"].landing_target(np.array([3.0, 4.0, 0.0]), np.zeros(3), math.pi / 2)[4:6] \
        == pytest.approx((4.0, -3.0))
    for kind, wrong in (("px4", "ardupilot"), ("ardupilot", "px4")):
        ap = SimAutopilot(kind)
        try:
            msg = mav.MAVLink(None, srcSystem=1, srcComponent=191)
            frame, ax, ay, dist, x, y, z = lt[wrong]
            packet = msg.landing_target_encode(0, 0, frame, ax, ay, dist, 0, 0, x, y, z, (1, 0, 0, 0), 0, 1)
            ap._on_landing_target(packet)
            assert ap.targets == {"accepted": 0, "refused": 1, "times": [], "lost": 0}
            assert ap.texts == [{"px4": "landing target: coordinate frame 12 unsupported",
                                 "ardupilot": "Plnd: Frame not supported"}[kind]]
            # PX4 refuses OFFBOARD without a setpoint stream; ArduPilot ignores setpoints outside GUIDED
            cmd = msg.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, *(
                (6, 0) if kind == "px4" else (4, 0)), 0, 0, 0, 0)
            sp = msg.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0, 1, 2, -3,
                                                          0, 0, 0, 0, 0, 0, 0, 0)
            if kind == "px4":
                ap._on_command_long(cmd)
                assert ap.mode == PX4_HOLD
            else:
                ap._on_set_position_target_local_ned(sp)
                assert list(ap.refused) == ["setpoint outside GUIDED"] and ap.setpoint is None
        finally:
            ap.close()


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_a_link_dropped_for_2_s_is_waited_out_and_control_taken_back(kind):
    # GIVEN the link cut both ways for 2 s, a second into the mission (link_timeout_s is 5 s)
    record, sim, ap, _ = _fly(kind, sever=(1.0, 2.0))
    # THEN the mission goes on and lands on its site; PX4 fell back to Hold (offboard lost) and was
    # switched to OFFBOARD again; ArduPilot held its last target in GUIDED
    assert record["outcome"] == "landed"
    assert math.hypot(sim.touchdown[0] - record["site"]["x"], sim.touchdown[1] - record["site"]["y"]) < 0.3
    failsafes = [why for _, why in ap.log if "offboard lost" in why]
    if kind == "px4":
        assert len(failsafes) == 1
        assert sum(1 for _, why in ap.log if why == f"commanded: mode {PX4_HOLD} -> {PX4_OFFBOARD}") == 2
    else:
        assert not failsafes and sum(1 for _, why in ap.log if why.startswith("commanded")) == 2


def test_a_link_lost_for_longer_than_link_timeout_stops_the_mission():
    with pytest.raises(ConnectionLostError, match=r"has not been heard for .*mavlink.link_timeout_s = 1 s"):
        _fly("px4", sever=(0.5, 3.0), link_timeout_s=1.0)


def test_the_autopilot_must_be_the_one_configured_and_must_answer():
    ap = SimAutopilot("ardupilot")
    cases = [(_cfg(connection=f"udpout:127.0.0.1:{ap.port}", autopilot="px4"),
              "mavlink.autopilot is 'px4' but the autopilot .* ArduPilot"),
             (_cfg(connection="udpout:127.0.0.1:9", connect_timeout_s=0.5),
              "did not finish announcing itself")]
    try:
        for cfg, message in cases:
            sim = AutopilotSimulator(cfg, EmbeddedSimulator(cfg, 0, city=plaza_world()))
            try:
                with pytest.raises(SimulatorError, match=message):
                    sim.reset(0)
            finally:
                sim.close()
    finally:
        ap.close()
