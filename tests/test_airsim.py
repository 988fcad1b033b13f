"""The AirSim adapter (landsite.sim.airsim) against a local msgpack-RPC AirSim, the NED conventions
(landsite.sim.ned), recordings and their replay (landsite.sim.recording), flying through an autopilot
(landsite.sim.mavlink), and `landsite fly --sim airsim` / `landsite replay`.

The AirSim is ``tests/airsim_fake.py``: a real socket server over a hand-built 100 m world, talked
to by the real cosysairsim client. Budget: about a minute on two cores (the renderer's first compile
and one closed-loop mission in AirSim dominate).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from airsim_fake import BASE, ORIGIN, ColourSegmenter, FakeAirSim, Server, fly_plaza, free_port, plaza_world
from airsim_fake import MICROSOFT_PALETTE as FAKE_MICROSOFT_PALETTE
from autopilot_sim import SimAutopilot
from landsite.belief import BeliefGrid
from landsite.cli import main
from landsite.config import load_config
from landsite.errors import ConfigError, ConnectionLostError, FileFormatError, InputError, SimulatorError
from landsite.labels import NUM_CLASSES, label_id
from landsite.sensing.camera import BodyPose, Mount, camera_to_world, project
from landsite.sim import Simulator, check_simulator
from landsite.sim.airsim import AirSimSimulator
from landsite.sim.conformance import check_truth
from landsite.sim.embedded import EmbeddedSimulator
from landsite.sim.ned import NedFrame, quaternion_from_euler_ned, quaternion_matrix, yaw_from_ned, yaw_to_ned
from landsite.sim.recording import EVENTS, Recorder, Recording, replay
from landsite.world.prior_map import operator_prior_map
from worlds import CLEAN_ORACLE

PLAZA = (10.0, 34.0, 30.0, 54.0)  # x0, x1, y0, y1 of the plaza (airsim_fake.plaza_world)
#: One sensor model for every level (the shipped rates are one per default level): for the
#: configurations below that fly other levels.
ONE_RATE = {"theta": 0.3, "hit": 0.9, "false_alarm": 0.1, "groups": {}}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """The world, its prior rasters and segmentation mapping on disk, and a running AirSim over it."""
    d = tmp_path_factory.mktemp("airsim")
    city = plaza_world()
    cfg = load_config(overrides=BASE)
    prior = operator_prior_map(city, cfg)
    np.save(d / "labels.npy", prior.label)
    np.save(d / "heights.npy", prior.height)
    (d / "segmentation.toml").write_text('[labels]\n"Road.*" = "road"\n"Tower.*" = "building"\n')
    api = FakeAirSim(city, cfg)
    with Server(api) as server:
        airsim = {"port": server.port, "prior_labels": str(d / "labels.npy"),
                  "prior_heights": str(d / "heights.npy"), "origin_x": ORIGIN[0], "origin_y": ORIGIN[1]}
        yield {"dir": d, "city": city, "api": api, "server": server, "airsim": airsim,
               "seg": str(d / "segmentation.toml")}


@pytest.fixture(scope="module")
def microsoft(world):
    """A Microsoft AirSim 1.8 over the same world (BGR images, its palette, the `external` argument)."""
    api = FakeAirSim(world["city"], load_config(overrides=BASE), flavour="microsoft")
    with Server(api) as server:
        yield {**world, "api": api, "server": server, "airsim": {**world["airsim"], "port": server.port}}


def _cfg(world, **airsim):
    return load_config(overrides={**BASE, "airsim": {**world["airsim"], **airsim}})


# ---- NED conventions ---------------------------------------------------------------------------


def test_ned_frame_positions_headings_and_quaternion_order():
    frame = NedFrame((100.0, 200.0, 5.0))
    # 3 m north, 4 m east, 10 m down of the origin
    assert frame.to_enu([3.0, 4.0, 10.0]).tolist() == [104.0, 203.0, -5.0]
    assert np.allclose(frame.to_ned(frame.to_enu([[1.0, -2.0, 3.0]])), [[1.0, -2.0, 3.0]])
    # landsite yaw 0 (east) is NED yaw +90 deg; north is 0 in NED, +90 deg in landsite
    assert yaw_to_ned(0.0) == pytest.approx(math.pi / 2)
    assert yaw_to_ned(math.pi / 2) == pytest.approx(0.0)
    assert yaw_from_ned(yaw_to_ned(2.5)) == pytest.approx(2.5)
    # (w, x, y, z): a quarter turn about NED z (down) is a clockwise turn seen from above
    r = quaternion_matrix((math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)))
    assert np.allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])  # north -> east
    # a drone heading east in NED is yaw 0 in landsite, level
    pose = frame.body_pose([0.0, 0.0, -50.0], quaternion_from_euler_ned(math.pi / 2, 0.0, 0.0))
    assert (pose.z, pose.yaw, pose.pitch, pose.roll) == pytest.approx((55.0, 0.0, 0.0, 0.0), abs=1e-12)
    # nose up 10 deg in NED is nose up in landsite too (landsite pitch is about body y = left: negative)
    up = frame.body_pose([0.0, 0.0, 0.0], quaternion_from_euler_ned(0.0, math.radians(10), 0.0))
    assert up.pitch == pytest.approx(-math.radians(10)) and up.yaw == pytest.approx(math.pi / 2)
    # a nadir camera on a drone heading north sees north at the top of the image and east on the right,
    # exactly landsite's nadir mount at yaw 90 deg
    t = frame.camera_to_world([0.0, 0.0, -95.0], quaternion_from_euler_ned(0.0, -math.pi / 2, 0.0))
    assert np.allclose(t, camera_to_world(BodyPose(100.0, 200.0, 100.0, math.pi / 2)))


def test_ned_conversions_refuse_bad_input():
    with pytest.raises(InputError, match="zero norm"):
        quaternion_matrix((0.0, 0.0, 0.0, 0.0))
    with pytest.raises(InputError, match="4 finite numbers"):
        quaternion_matrix((1.0, np.nan, 0.0, 0.0))
    with pytest.raises(InputError, match="NED origin"):
        NedFrame((0.0, 1.0))
    with pytest.raises(InputError, match="camera position"):
        NedFrame((0.0, 0.0, 0.0)).camera_to_world([0.0, np.inf, 0.0], (1.0, 0.0, 0.0, 0.0))


# ---- the adapter over RPC ----------------------------------------------------------------------


def test_check_simulator_passes_over_the_rpc_server(world):
    sim = AirSimSimulator(_cfg(world), 0)
    assert isinstance(sim, Simulator)
    done = check_simulator(sim, seed=3)
    assert done[-1] == "reset(seed) is deterministic" and len(done) == 10
    assert sim.touchdown_truth(None) is None and sim.cells_truth([0], 0.0) is None
    sim.reset(0)
    assert sim.truth(sim.capture()) is None  # no segmentation mapping: no truth
    seg = AirSimSimulator(_cfg(world, segmentation=world["seg"]), 0)
    check_simulator(seg, seed=3)
    assert world["api"].segmentation_ids == {".*": label_id("void"), "Road.*": label_id("road"),
                                             "Tower.*": label_id("building")}


def test_check_simulator_catches_truth_that_comes_and_goes():
    class Patchy(EmbeddedSimulator):
        def truth(self, frame):  # truth for the first frame only
            return super().truth(frame) if frame.frame_id == 0 else None

    with pytest.raises(SimulatorError, match="None for every frame or for none"):
        check_simulator(Patchy(load_config(overrides=BASE), 0, city=plaza_world()))


@pytest.mark.parametrize("flavour", ["cosys", "microsoft"])
def test_frames_follow_landsite_conventions(world, microsoft, flavour):
    # GIVEN the drone flown to the north-east corner (over the 40 m tower), heading east, in either server
    world = world if flavour == "cosys" else microsoft
    api, city = world["api"], world["city"]
    sim = AirSimSimulator(_cfg(world, segmentation=world["seg"]), 0)
    assert sim.flavour.name == flavour  # told apart by getServerVersion
    sim.fly_to([70.0, 75.0, 100.0], 0.0)
    frame = sim.capture()
    # THEN the frame's transform is landsite's nadir camera at the true pose, the image is AirSim's
    # scene in RGB order, and the depth is planar with NaN beyond the area
    t_true = camera_to_world(api.flight.true_pose(), Mount())
    assert np.allclose(frame.t_world_camera, t_true, atol=1e-9)
    assert frame.altitude == pytest.approx(100.0) and frame.pose.yaw == pytest.approx(0.0, abs=1e-12)
    rgb, depth, cov = api.renderer.render_with_coverage(t_true, api.k, np.random.default_rng(0))
    assert np.array_equal(np.isnan(frame.depth), np.isnan(depth)) and np.isnan(frame.depth).any()
    assert np.allclose(frame.depth, depth, equal_nan=True)
    assert np.abs(frame.rgb.astype(int) - rgb.astype(int)).max() <= 12  # sensor noise only
    # red and blue where they belong: the other byte order is far off on the coloured roofs
    swapped = np.abs(frame.rgb[..., ::-1].astype(int) - rgb.astype(int))
    assert swapped.max() >= 20 and swapped.mean() > 3 * np.abs(frame.rgb.astype(int) - rgb.astype(int)).mean()
    (u, v), _ = project(np.array([70.0, 75.0, 40.0]), frame.t_world_camera, frame.intrinsics)
    assert frame.depth[round(v), round(u)] == pytest.approx(60.0, abs=0.01)  # the tower's roof
    # a pixel of the plaza (south-west) back-projects onto the plaza
    (u, v), _ = project(np.array([30.0, 50.0, 0.0]), frame.t_world_camera, frame.intrinsics)
    assert frame.depth[round(v), round(u)] == pytest.approx(100.0, abs=0.01)
    # AND the truth is the segmentation turned back into labels
    truth = sim.truth(frame)
    check_truth(truth, frame)
    labels = truth.argmax(axis=0)
    hit = np.isfinite(frame.depth)
    assert np.array_equal(labels[hit], cov.argmax(axis=0)[hit])
    assert labels[round(v), round(u)] == city.label[round(50.0 / 0.25), round(30.0 / 0.25)]
    assert truth.shape == (NUM_CLASSES, *frame.shape)
    other = EmbeddedSimulator(load_config(overrides=BASE), 0, city=plaza_world()).capture()
    with pytest.raises(SimulatorError, match="not captured by this simulator"):
        sim.truth(other)


def test_the_fake_servers_are_as_strict_as_cosys_and_microsofts(world, microsoft):
    import cosysairsim
    from msgpackrpc.error import RPCError

    cosys_client = cosysairsim.MultirotorClient(port=world["server"].port, timeout_value=10)
    ms_client = cosysairsim.MultirotorClient(port=microsoft["server"].port, timeout_value=10)
    assert cosys_client.getServerVersion() == 4 and ms_client.getServerVersion() == 1
    # rpclib counts the arguments: Cosys's client calls simGetImages with two, Microsoft binds three
    request = [cosysairsim.ImageRequest("bottom_center", cosysairsim.ImageType.Scene, False, False)]
    with pytest.raises(RPCError, match=r"'simGetImages' was called with an invalid number of arguments. "
                                       r"Expected: 3, got: 2"):
        ms_client.simGetImages(request)
    with pytest.raises(RPCError, match="Expected: 2, got: 3"):
        cosys_client.client.call("simGetCameraInfo", "bottom_center", "", False)
    # msgpack-c converts each argument to its C++ type: an integer is no bool, a float no int
    for client in (cosys_client, ms_client):
        with pytest.raises(RPCError, match=r"'armDisarm' \(called with 2 arg\(s\)\) threw .*std::bad_cast"):
            client.client.call("armDisarm", 1, "")
        with pytest.raises(RPCError, match="std::bad_cast"):
            client.client.call("simSetSegmentationObjectID", "Road.*", 2.0, True)
        with pytest.raises(RPCError, match="could not find function 'simGetSomething' with argument count 0"):
            client.client.call("simGetSomething")
    # each image is stamped after its own readback; the bytes are R, G, B on Cosys, B, G, R on Microsoft
    two = request * 2
    a = cosys_client.simGetImages(two)
    b = [cosysairsim.ImageResponse.from_msgpack(r)
         for r in ms_client.client.call("simGetImages", two, "", False)]
    assert a[1].time_stamp - a[0].time_stamp == b[1].time_stamp - b[0].time_stamp == 1_000_000
    assert "annotation_name" not in vars(b[0]) and "annotation_name" in vars(a[0])
    ca = np.frombuffer(a[0].image_data_uint8, np.uint8).reshape(480, 640, 3).astype(int)
    cb = np.frombuffer(b[0].image_data_uint8, np.uint8).reshape(480, 640, 3)[..., ::-1].astype(int)
    assert np.abs(ca - cb).max() <= 24  # the same scene (sensor noise aside), channels reversed
    # the palettes: Cosys's instance colour map, Microsoft's seg_rgbs (id 0 black, 1 and 2 from its docs)
    ms = np.loadtxt(FAKE_MICROSOFT_PALETTE, dtype=np.uint8, comments="#")
    assert ms.shape == (256, 3) and len({tuple(c) for c in ms.tolist()}) == 256
    assert ms[:3].tolist() == [[0, 0, 0], [153, 108, 6], [112, 105, 191]] and ms[255].tolist() == [255] * 3


def test_the_server_flavour_is_configured_or_found(world, microsoft):
    assert AirSimSimulator(_cfg(microsoft, server="microsoft"), 0).flavour.rgb is False
    assert AirSimSimulator(_cfg(world, server="cosys"), 0).flavour.external is False
    with pytest.raises(ConfigError, match=r"airsim.server is 'microsoft' but AirSim at .* reports server "
                                          r"version 4, Cosys-AirSim's: set airsim.server = 'cosys'"):
        AirSimSimulator(_cfg(world, server="microsoft"), 0)
    with pytest.raises(ConfigError, match="airsim.server"):
        load_config(overrides={"airsim": {"server": "unreal"}})


def test_a_collision_is_reported_and_ends_the_flight(world):
    sim = AirSimSimulator(_cfg(world), 0)
    sim.fly_to([70.0, 40.0, 30.0])
    rep = sim.fly_to([70.0, 80.0, 30.0])  # into the 40 m tower at y = 60 m
    assert rep.collision and rep.collision_at[1] == pytest.approx(60.0 - 0.5, abs=0.2)
    with pytest.raises(SimulatorError, match="crashed"):
        sim.capture()


def test_airsim_errors_name_what_to_fix(world, tmp_path):
    port = free_port()
    with pytest.raises(ConnectionLostError, match=f"AirSim at 127.0.0.1:{port} did not answer"):
        AirSimSimulator(_cfg(world, port=port), 0)
    with pytest.raises(ConfigError, match="airsim.prior_labels is unset"):
        AirSimSimulator(_cfg(world, prior_labels=None), 0)
    with pytest.raises(SimulatorError, match="FOV_Degrees"):
        AirSimSimulator(load_config(overrides={**BASE, "camera": {"hfov_deg": 80.0},
                                               "airsim": world["airsim"]}), 0)
    small = load_config(overrides={**BASE, "camera": {"width": 320, "height": 240},
                                   "mission": {"levels": [200.0, 100.0, 20.0], "level_budget_s": [300.0]},
                                   "sensing": ONE_RATE, "airsim": world["airsim"]})
    with pytest.raises(SimulatorError, match="gives 640 x 480 px images"):
        AirSimSimulator(small, 0).capture()
    with pytest.raises(SimulatorError, match="no camera 'front_center'"):
        AirSimSimulator(_cfg(world, camera="front_center"), 0).capture()
    (tmp_path / "bad.toml").write_text('[labels]\n"Road.*" = "asphalt"\n')
    with pytest.raises(ConfigError, match="asphalt"):
        AirSimSimulator(_cfg(world, segmentation=str(tmp_path / "bad.toml")), 0)
    (tmp_path / "none.toml").write_text('[labels]\n"NoSuchMesh.*" = "road"\n')
    with pytest.raises(SimulatorError, match="no mesh of the AirSim world matches 'NoSuchMesh"):
        AirSimSimulator(_cfg(world, segmentation=str(tmp_path / "none.toml")), 0)


def test_a_timeout_a_malformed_image_a_torn_capture_and_a_failed_command_are_reported_never_used(world):
    api = FakeAirSim(world["city"], load_config(overrides=BASE))
    with Server(api) as server:
        sim = AirSimSimulator(_cfg(world, port=server.port, rpc_timeout_s=1.0, timeout_s=30.0), 0)
        api.short_scene = True
        with pytest.raises(SimulatorError, match=r"921597 bytes, expected 640 x 480 x 3"):
            sim.capture()
        # the images of one capture stamped within one physics step are one capture; a pose that
        # changed between them, or stamps further apart, are not
        api.short_scene, api.torn = False, True
        with pytest.raises(SimulatorError, match="differ in camera pose .* not one capture"):
            sim.capture()
        api.torn, api.readback_ns = False, 3_500_000  # two images (no segmentation here)
        with pytest.raises(SimulatorError, match=r"3.500 ms apart .* airsim.capture_skew_s = 3 ms"):
            sim.capture()
        api.readback_ns = 2_500_000
        frame = sim.capture()
        assert frame.frame_id == 0  # nothing of the refused captures was used
        assert frame.timestamp == pytest.approx(sim.time) and sim.time >= 0.0025  # the last image's stamp
        # a command AirSim answers false (not completed in time) stops the flight with an error
        api.refuse.add("moveToPosition")
        with pytest.raises(SimulatorError, match=r"moveToPosition\(.*\) did not complete .*answered false"):
            sim.fly_to([22.0, 42.0, 60.0])
        api.refuse = {"armDisarm"}
        with pytest.raises(SimulatorError, match="refused to arm"):
            sim.reset(0)
        api.refuse.clear()
        sim.reset(0)
        # no answer within the RPC timeout (1 s here; a leg may take timeout_s, 30 s)
        api.slow["simGetImages"] = 3.5
        with pytest.raises(ConnectionLostError, match="did not answer simGetImages .*TimeoutError"):
            sim.capture()


def test_segmentation_ids_of_the_environment_map_to_labels(world, tmp_path):
    ids = tmp_path / "ids.toml"
    ids.write_text('[ids]\n"1" = "building"\n"2" = "road"\n"4" = "plaza"\n')
    sim = AirSimSimulator(_cfg(world, segmentation=str(ids)), 0)
    frame = sim.capture()  # over the plaza: road and buildings around it, void beyond the area
    labels = sim.truth(frame).argmax(axis=0)
    assert set(np.unique(labels).tolist()) == {label_id(n) for n in ("void", "building", "road", "plaza")}
    assert np.all(labels[np.isnan(frame.depth)] == label_id("void"))
    ids.write_text('[ids]\n"1" = "building"\n"2" = "road"\n')
    with pytest.raises(SimulatorError, match="is no label's"):
        AirSimSimulator(_cfg(world, segmentation=str(ids)), 0).capture()
    ids.write_text('[ids]\n"300" = "road"\n')
    with pytest.raises(ConfigError, match="'300' is not an integer in 0..255"):
        AirSimSimulator(_cfg(world, segmentation=str(ids)), 0)
    ids.write_text('[ids]\n"2" = "road"\n[labels]\n"R.*" = "road"\n')
    with pytest.raises(ConfigError, match=r"needs one \[labels\] table"):
        AirSimSimulator(_cfg(world, segmentation=str(ids)), 0)


def test_airsim_settings_for_the_nadir_camera(tmp_path, capsys):
    (tmp_path / "c.toml").write_text("[camera]\nhfov_deg = 80.0\n[airsim]\nvehicle = \"Scout\"\n")
    assert main(["airsim", "settings", "--out", str(tmp_path / "settings.json"),
                 "--config", str(tmp_path / "c.toml")]) == 0
    s = json.loads((tmp_path / "settings.json").read_text())
    cam = s["Vehicles"]["Scout"]["Cameras"]["bottom_center"]
    assert cam["Pitch"] == -90.0 and s["SimMode"] == "Multirotor"
    assert {(c["ImageType"], c["Width"], c["Height"], c["FOV_Degrees"]) for c in cam["CaptureSettings"]} == {
        (0, 640, 480, 80.0), (1, 640, 480, 80.0), (5, 640, 480, 80.0)}
    assert "looking down" in capsys.readouterr().out


# ---- `landsite fly --sim airsim`, the autopilot and recordings --------------------------------------


def _airsim_toml(path, world, **airsim):
    a = {**world["airsim"], **airsim}
    path.write_text("[flight]\nnavigation_noise = false\n[mission]\ndestination_x = 22.0\n"
                    "destination_y = 42.0\ndirect_confirm = false\n[oracle]\n"  # every level: more frames
                    + "".join(f"{k} = {json.dumps(v)}\n" for k, v in CLEAN_ORACLE.items()) + "[airsim]\n"
                    + "".join(f"{k} = {json.dumps(v)}\n" for k, v in a.items()))
    return path


@pytest.fixture(scope="module")
def flight(world, tmp_path_factory):
    """`landsite record` in AirSim (with truth for the oracle), flown through a simulated PX4."""
    d = tmp_path_factory.mktemp("flight")
    conf = _airsim_toml(d / "airsim.toml", world, segmentation=world["seg"])
    autopilot = SimAutopilot("px4", (0.0, 0.0, -100.0))  # over AirSim's origin, where the drone climbs
    argv = ["record", str(d / "rec"), "--sim", "airsim", "--airsim-host", "127.0.0.1",
            "--airsim-port", str(world["server"].port), "--config", str(conf), "--sensor", "oracle",
            "--out", str(d / "out")]
    # the same mission without the autopilot first: a fresh checkout compiles its kernels on their
    # first call, seconds in which the interpreter runs no other thread (the link's stream included)
    assert main([argv[0], str(d / "warm-rec"), *argv[2:-1], str(d / "warm")]) == 0
    argv += ["--mavlink", f"udpout:127.0.0.1:{autopilot.port}", "--mcap", str(d / "mission.mcap")]
    try:
        assert main(argv) == 0
    finally:
        autopilot.close()
    return {"dir": d, "mission": json.loads((d / "out" / "mission.json").read_text()), "autopilot": autopilot}


def test_cli_fly_in_airsim_lands_records_and_hands_off(flight):
    # THEN it lands on the plaza, unjudged (AirSim cannot judge a footprint), with the usual outputs
    m, out = flight["mission"], flight["dir"] / "out"
    assert m["simulator"] == "airsim" and m["outcome"] == "landed" and m["site_safe"] is None
    x0, x1, y0, y1 = PLAZA
    assert x0 <= m["site"]["x"] <= x1 and y0 <= m["site"]["y"] <= y1
    assert (out / "report.html").exists() and (out / "descent.gif").exists()
    # AND it flew through the autopilot: every setpoint a leg flown (in its local NED frame, heading
    # north), streamed at the configured rate and never lost to the autopilot's failsafe, and the
    # precision landing onto the declared site
    ap = flight["autopilot"]
    flown = {(round(y - ORIGIN[1], 3), round(x - ORIGIN[0], 3), round(-z, 3), 0.0)
             for _, x, y, z in m["trajectory"][:-1]}
    assert len(ap.setpoints) >= 5 and ap.setpoints <= flown and not ap.refused
    assert np.median(np.diff(ap.setpoint_times)) < 0.15 and not ap.failsafes
    assert ap.landed == mavlink2.MAV_LANDED_STATE_ON_GROUND and ap.targets["lost"] == 0
    assert ap.position[:2] == pytest.approx((m["site"]["y"] - ORIGIN[1], m["site"]["x"] - ORIGIN[0]), abs=0.3)
    assert ap.targets["accepted"] > 5 and ap.targets["refused"] == 0
    assert ap.named["LS_FOOT_P"] == pytest.approx(m["site"]["p_footprint"], abs=1e-6)
    assert ap.named["LS_CLEAR_P"] == pytest.approx(m["site"]["p_clear"], abs=1e-6)
    # AND the MCAP of the mission holds its frames and maps
    from mcap.reader import make_reader

    with open(flight["dir"] / "mission.mcap", "rb") as fh:
        counts = make_reader(fh).get_summary().statistics.channel_message_counts
        topics = {c.id: c.topic for c in make_reader(fh).get_summary().channels.values()}
    by_topic = {topics[i]: n for i, n in counts.items()}
    assert by_topic["/landsite/camera/image"] == m["flight"]["frames"]
    maps = sum(n for t, n in by_topic.items() if t.startswith("/landsite/exceedance/"))
    assert maps == len(m["level_closes"])
    # AND the recording holds every frame and the level closes
    r = Recording.load(flight["dir"] / "rec")
    frames = [e for e in r.events if "frame" in e]
    assert len(frames) == m["flight"]["frames"] and r.sensor == "oracle" and r.seed == 0
    assert [e["close"] for e in r.events if "close" in e] == [c["level"] for c in m["level_closes"]]


def test_a_mission_flies_in_microsoft_airsim_as_in_cosys(microsoft, flight, tmp_path):
    # GIVEN Microsoft AirSim 1.8 (BGR bytes, its palette, `external`) over the same world
    conf = _airsim_toml(tmp_path / "c.toml", microsoft, segmentation=microsoft["seg"])
    # WHEN the same mission flies there, the oracle reading the truth from its segmentation
    assert main(["fly", "--sim", "airsim", "--config", str(conf), "--sensor", "oracle",
                 "--out", str(tmp_path / "out")]) == 0
    # THEN it lands where it landed in Cosys-AirSim, frame for frame
    m, ref = json.loads((tmp_path / "out" / "mission.json").read_text()), flight["mission"]
    assert m["outcome"] == "landed" and m["site"] == ref["site"] and m["frames"] == ref["frames"]
    assert microsoft["api"].calls["simGetImages"] >= len(m["frames"])


def test_airsim_going_away_stops_the_mission_and_resume_continues_it(world, flight, tmp_path, capsys):
    # GIVEN an AirSim that stops answering after 4 captures (timeout 1 s)
    port = free_port()
    conf = _airsim_toml(tmp_path / "c.toml", world, segmentation=world["seg"], port=port, timeout_s=1.0)
    argv = ["fly", "--sim", "airsim", "--config", str(conf), "--sensor", "oracle",
            "--out", str(tmp_path / "out")]
    dying = FakeAirSim(world["city"], load_config(overrides=BASE))
    dying.die_after_images = 4
    with Server(dying, port):
        # THEN the mission stops with an error naming AirSim, and how to resume
        assert main(argv) == 1  # the environment failed: exit 1, one line, the state kept
    err = capsys.readouterr().err
    assert f"AirSim at 127.0.0.1:{port} did not answer" in err and "--resume" in err
    assert json.loads((tmp_path / "out" / "state" / "state.json").read_text())["frames"]
    # WHEN AirSim is back (same address) and the mission resumes
    with Server(FakeAirSim(world["city"], load_config(overrides=BASE)), port):
        assert main([*argv, "--resume"]) == 0
    # THEN it ends as the uninterrupted flight did
    resumed = json.loads((tmp_path / "out" / "mission.json").read_text())
    ref = flight["mission"]
    for key in ("outcome", "site", "touchdown", "batches", "phases", "level_closes", "decisions", "frames"):
        assert resumed[key] == ref[key], key


def test_cli_fly_in_airsim_refuses_what_it_cannot_do(world, tmp_path, capsys):
    port = str(world["server"].port)
    conf = tmp_path / "c.toml"
    conf.write_text("[airsim]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in world["airsim"].items()
                                          if k != "port"))
    base = ["fly", "--sim", "airsim", "--airsim-port", port, "--config", str(conf),
            "--out", str(tmp_path / "o")]
    assert main([*base, "--sensor", "oracle"]) == 2
    assert "airsim.segmentation" in capsys.readouterr().err
    assert main([*base, "--strategy", "omniscient"]) == 2
    assert "only the embedded simulator" in capsys.readouterr().err


# ---- replay ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    path = tmp_path_factory.mktemp("live") / "rec"
    mission, record = fly_plaza(path)
    return path, mission, record


def test_replay_reproduces_the_live_belief_maps_exactly(live, tmp_path):
    path, mission, record = live
    assert record["outcome"] == "landed"
    result = replay(Recording.load(path), ColourSegmenter())
    closed = [info["trials"] > 0 for info in mission.level_map_info]
    live_maps = [m for m, c in zip(mission.level_maps, closed, strict=True) if c]
    assert len(result.closes) == len(live_maps) >= 2
    assert np.array_equal(result.level_maps, np.stack(live_maps))
    a, b = mission.belief, result.belief
    for name in ("alpha0", "beta0", "weights", "history"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.trial_counts(), b.trial_counts()) and a.trial_counts().sum() > 0
    assert [c["trials"] for c in result.closes] == [i["trials"] for i, c in
                                                    zip(mission.level_map_info, closed, strict=True) if c]
    assert result.sensed == sum(1 for f in record["frames"] if f["frame_level"] is not None)
    # written maps read back identical
    from landsite.report.replay import write_replay

    paths = write_replay(result, Recording.load(path), tmp_path / "out")
    assert np.array_equal(BeliefGrid.load(paths["belief"]).history, a.history)
    with np.load(paths["level_maps"]) as z:
        assert np.array_equal(z["exceedance"], result.level_maps)
    assert "<img" in paths["report"].read_text()


def test_a_tampered_recording_is_refused(live, tmp_path):
    import shutil

    path = tmp_path / "rec"
    shutil.copytree(live[0], path)
    lines = (path / EVENTS).read_text().splitlines()
    first = json.loads(lines[0])
    first["level"] = 3
    (path / EVENTS).write_text("\n".join([json.dumps(first), *lines[1:]]) + "\n")
    with pytest.raises(FileFormatError, match="recorded at level 3 but its altitude"):
        replay(Recording.load(path), ColourSegmenter())
    close = next(n for n, line in enumerate(lines) if '"close"' in line)
    level = json.loads(lines[close])["close"]  # the survey's level: the first level the drone reaches
    (path / EVENTS).write_text("\n".join([lines[close], *lines]) + "\n")
    with pytest.raises(FileFormatError, match=f"line 1: closes level {level}, but no level is open"):
        replay(Recording.load(path), ColourSegmenter())
    (path / EVENTS).write_text(lines[0][:40] + "\n")
    with pytest.raises(FileFormatError, match="line 1 is not valid JSON"):
        Recording.load(path)
    with pytest.raises(FileFormatError, match="holds no recording"):
        Recording.load(tmp_path)
    with pytest.raises(InputError, match="already holds a recording"):
        Recorder(live[0], load_config(), seed=0, sensor="x")


@pytest.mark.parametrize("damage, message", [
    ("missing", "frame 0.*rgb image .*000000.png.* does not exist"),
    ("depth_size", r"frame 0.*depth .*000000.npy.* declares the shape \(479, 640\), expected \(480, 640\)"),
    ("nan_pose", "line 1 is not valid JSON: NaN is not a JSON number"),
])
def test_a_broken_frame_is_a_clear_error_naming_it_and_nothing_is_written(live, tmp_path, damage, message):
    import shutil

    path = tmp_path / "rec"
    shutil.copytree(live[0], path)
    lines = (path / EVENTS).read_text().splitlines()
    first = json.loads(lines[0])
    if damage == "missing":
        (path / first["rgb"]).unlink()
    elif damage == "depth_size":
        np.save(path / first["depth"], np.load(path / first["depth"])[:-1])
    else:
        first["pose"]["x"] = float("nan")
        del first["t_world_camera"]
    (path / EVENTS).write_text("\n".join([json.dumps(first), *lines[1:]]) + "\n")
    out = tmp_path / "out"
    assert main(["replay", str(path), "--out", str(out)]) == 2
    with pytest.raises(FileFormatError, match=message):
        replay(Recording.load(path), ColourSegmenter())
    assert not out.exists()


def test_cli_replays_a_hand_written_recording_with_bisenet(tmp_path, capsys):
    # GIVEN a recording written by hand as docs/airsim.md says: a small camera, poses instead of
    # transforms, .npy priors in grid order, a configuration for two levels
    cfg = load_config(overrides={**BASE, "camera": {"width": 160, "height": 120},
                                 "mission": {"levels": [30.0, 10.0], "level_budget_s": [100.0]},
                                 "sensing": ONE_RATE})
    sim = EmbeddedSimulator(cfg, 0, city=plaza_world())
    rec = tmp_path / "hand"
    (rec / "frames").mkdir(parents=True)
    prior = sim.prior_map()
    np.save(rec / "labels.npy", prior.label)
    g = prior.grid
    (rec / "recording.json").write_text(json.dumps({
        "format": "landsite-recording", "version": 1, "config": json.loads(cfg.model_dump_json()),
        "intrinsics": sim.intrinsics.as_dict()}))  # no grid, no prior: given to replay with --prior
    from PIL import Image

    events = []
    for n, (x, y, z) in enumerate([(22.0, 42.0, 30.0), (22.0, 42.0, 10.0), (26.0, 44.0, 10.0)]):
        sim.place([x, y, z], math.pi / 2)
        f = sim.capture()
        Image.fromarray(f.rgb).save(rec / "frames" / f"{n}.png")
        np.save(rec / "frames" / f"{n}.npy", f.depth)
        if n == 1:
            events.append({"close": 1})
        events.append({"frame": n, "rgb": f"frames/{n}.png", "depth": f"frames/{n}.npy",
                       "timestamp": f.timestamp, "level": 1 if n == 0 else 2, "pose": f.pose.as_dict()})
    events.append({"close": 2})
    (rec / EVENTS).write_text("".join(json.dumps(e) + "\n" for e in events))
    # WHEN it is replayed from the command line
    assert g.x0 == g.y0 == 0.0
    assert main(["replay", str(rec), "--out", str(tmp_path / "out"), "--prior", str(rec / "labels.npy")]) == 0
    out = capsys.readouterr().out
    assert "replayed 3 frames (3 sensed) and 2 level closes" in out
    summary = json.loads((tmp_path / "out" / "replay.json").read_text())
    assert [c["frames"] for c in summary["closes"]] == [1, 2] and summary["closes"][0]["trials"] > 0
    assert (tmp_path / "out" / "report.html").exists()
    # a directory without a recording, or a recording without a prior map, is a clear error
    (tmp_path / "empty").mkdir()
    assert main(["replay", str(tmp_path / "empty"), "--out", str(tmp_path / "o2")]) == 2
    assert "holds no recording" in capsys.readouterr().err
    assert main(["replay", str(rec), "--out", str(tmp_path / "o2")]) == 2
    assert "missing entry 'grid' (or give the prior map to the replay" in capsys.readouterr().err
    assert not (tmp_path / "o2").exists()
