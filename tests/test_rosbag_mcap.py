"""ROS 2 bags in (landsite.sim.rosbag, `landsite replay --bag`) and MCAP out (landsite.report.mcap_log,
`--mcap`): a landsite recording written as a ROS 2 bag with `rosbags` replays to the recording's own
belief maps, and the MCAP of a mission reads back with the `mcap` reader (Foxglove's protobuf
schemas decoded by mcap-protobuf-support) with the documented channels and the mission's values.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from airsim_fake import ColourSegmenter, fly_plaza
from landsite.cli import main
from landsite.errors import FileFormatError
from landsite.report.mcap_log import McapLog
from landsite.sim.ned import matrix_quaternion, quaternion_matrix
from landsite.sim.recording import Recording, replay
from landsite.sim.rosbag import load_bag

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
TOPICS = {"image": "/camera/image", "depth": "/camera/depth", "info": "/camera/camera_info",
          "pose": "/drone/pose", "close": "/landsite/level_close"}


@pytest.fixture(scope="module")
def plaza(tmp_path_factory):
    """The plaza mission, recorded and logged as MCAP."""
    d = tmp_path_factory.mktemp("plaza")
    log = McapLog(d / "mission.mcap")
    mission, record = fly_plaza(d / "rec", log)
    return {"dir": d, "mission": mission, "record": record, "rec": Recording.load(d / "rec"),
            "mcap": d / "mission.mcap", "log": log}


def _header(t: float, frame_id: str):
    ns = round(t * 1e9)
    stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def _quaternion(r):
    w, x, y, z = matrix_quaternion(r)
    return T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def write_bag(rec: Recording, path, *, closes=True, tf=True, rgb="rgb8", depth="32FC1",
              storage=StoragePlugin.SQLITE3) -> None:
    """The recording ``rec`` as a ROS 2 bag at ``path``: image, depth, camera info, the camera's TF
    (map -> camera_optical), the body's PoseStamped and (``closes``) the level closes."""
    Image, Info = T["sensor_msgs/msg/Image"], T["sensor_msgs/msg/CameraInfo"]
    Pose, UInt8 = T["geometry_msgs/msg/Pose"], T["std_msgs/msg/UInt8"]
    with Writer(path, version=8, storage_plugin=storage) as w:
        conn = {k: w.add_connection(TOPICS[k], kind, typestore=STORE) for k, kind in (
            ("image", Image.__msgtype__), ("depth", Image.__msgtype__), ("info", Info.__msgtype__),
            ("pose", "geometry_msgs/msg/PoseStamped"), ("close", "std_msgs/msg/UInt8"))}
        conn["tf"] = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=STORE)
        last = 0
        for ev in rec.events:
            if "close" in ev:
                if closes:
                    w.write(conn["close"], last + 1,
                            STORE.serialize_cdr(UInt8(data=ev["close"]), UInt8.__msgtype__))
                continue
            f = rec.frame(ev)
            ns = last = round(f.timestamp * 1e9)
            h, wd = f.shape
            k = f.intrinsics
            img = f.rgb if rgb == "rgb8" else f.rgb[..., ::-1]
            mm = np.nan_to_num(f.depth * 1000, nan=0.0).round()
            d = f.depth if depth == "32FC1" else np.where(mm < 2**16, mm, 0).astype(np.uint16)  # to 65.535 m
            msgs = {"image": Image(header=_header(f.timestamp, "camera_optical"), height=h, width=wd,
                                   encoding=rgb, is_bigendian=0, step=3 * wd,
                                   data=np.ascontiguousarray(img).reshape(-1)),
                    "depth": Image(header=_header(f.timestamp, "camera_optical"), height=h, width=wd,
                                   encoding=depth, is_bigendian=0, step=d.itemsize * wd,
                                   data=np.frombuffer(np.ascontiguousarray(d).tobytes(), np.uint8)),
                    "info": Info(header=_header(f.timestamp, "camera_optical"), height=h, width=wd,
                                 distortion_model="plumb_bob", d=np.zeros(5),
                                 k=np.array([k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1.0]), r=np.eye(3).ravel(),
                                 p=np.array([k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1.0, 0]), binning_x=0,
                                 binning_y=0, roi=T["sensor_msgs/msg/RegionOfInterest"](
                                     x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)),
                    "pose": T["geometry_msgs/msg/PoseStamped"](
                        header=_header(f.timestamp, "map"),
                        pose=Pose(position=T["geometry_msgs/msg/Point"](x=f.pose.x, y=f.pose.y, z=f.pose.z),
                                  orientation=_quaternion(f.pose.rotation)))}
            t_wc = f.t_world_camera
            if tf:
                msgs["tf"] = T["tf2_msgs/msg/TFMessage"](transforms=[T["geometry_msgs/msg/TransformStamped"](
                    header=_header(f.timestamp, "map"), child_frame_id="camera_optical",
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=T["geometry_msgs/msg/Vector3"](x=t_wc[0, 3], y=t_wc[1, 3], z=t_wc[2, 3]),
                        rotation=_quaternion(t_wc[:3, :3])))])
            for key in ("tf", "info", "pose", "depth", "image"):
                if key in msgs:
                    w.write(conn[key], ns, STORE.serialize_cdr(msgs[key], msgs[key].__msgtype__))


def _prior(rec: Recording):
    return rec.path / "prior_labels.npy", rec.path / "prior_heights.npy"


def _same_maps(a, b) -> None:
    assert np.array_equal(a.level_maps, b.level_maps) and len(a.closes) == len(b.closes) >= 2
    for name in ("alpha0", "beta0", "weights", "history"):
        assert np.array_equal(getattr(a.belief, name), getattr(b.belief, name)), name
    assert a.closes == b.closes


@pytest.mark.parametrize("closes", [True, False], ids=["closes recorded", "closes inferred"])
def test_a_bag_of_a_recording_replays_to_its_belief_maps_bit_for_bit(plaza, tmp_path, closes):
    rec = plaza["rec"]
    write_bag(rec, tmp_path / "bag", closes=closes)
    bag = load_bag(tmp_path / "bag", rec.cfg, _prior(rec))
    assert bag.closes_recorded is closes
    assert sum("frame" in e for e in bag.events) == plaza["record"]["flight"]["frames"]
    # the frames come back as the recording's: images and depth exactly, the camera through its TF
    first = next(e for e in rec.events if "frame" in e)
    f0, g0 = rec.frame(first), bag.frame(next(e for e in bag.events if "frame" in e))
    assert np.array_equal(f0.rgb, g0.rgb) and np.array_equal(f0.depth, g0.depth, equal_nan=True)
    assert np.allclose(f0.t_world_camera, g0.t_world_camera, atol=1e-12) and f0.intrinsics == g0.intrinsics
    # THEN the replay is the recording's, bit for bit (with the closes it inferred from the levels too)
    _same_maps(replay(bag, ColourSegmenter()), replay(rec, ColourSegmenter()))


def test_a_bag_in_bgr_with_millimetre_depth_and_only_a_pose_topic_reads_right(plaza, tmp_path):
    rec = plaza["rec"]
    write_bag(rec, tmp_path / "bag", tf=False, rgb="bgr8", depth="16UC1", storage=StoragePlugin.MCAP)
    cfg = rec.cfg.model_copy(update={"bag": rec.cfg.bag.model_copy(update={"pose_topic": TOPICS["pose"]})})
    bag = load_bag(tmp_path / "bag", cfg, _prior(rec))
    for e_rec, e_bag in zip((e for e in rec.events if "frame" in e), (e for e in bag.events if "frame" in e),
                            strict=True):
        f, g = rec.frame(e_rec), bag.frame(e_bag)
        assert np.array_equal(f.rgb, g.rgb)  # bgr8 turned back into RGB
        hit = np.nan_to_num(f.depth * 1000, nan=np.inf).round() < 2**16  # what 16-bit millimetres hold
        assert np.array_equal(hit, np.isfinite(g.depth)) and np.abs(f.depth - g.depth)[hit].max() <= 5e-4
        # the camera from the body's pose through the nadir mount
        assert np.allclose(f.t_world_camera, g.t_world_camera, atol=1e-9)
        assert g.pose.as_dict() == pytest.approx(f.pose.as_dict(), abs=1e-9)


def test_a_bag_without_what_the_replay_needs_is_refused_naming_it(plaza, tmp_path):
    rec = plaza["rec"]
    write_bag(rec, tmp_path / "bag", tf=False)
    with pytest.raises(FileFormatError, match="has no camera pose: no TF from 'map' to 'camera_optical'"):
        load_bag(tmp_path / "bag", rec.cfg, _prior(rec))
    cfg = rec.cfg.model_copy(update={"bag": rec.cfg.bag.model_copy(update={"image_topic": "/rgb"})})
    with pytest.raises(FileFormatError, match=r"has no sensor_msgs/msg/Image topic '/rgb' \(bag.\*_topic; "):
        load_bag(tmp_path / "bag", cfg, _prior(rec))
    with pytest.raises(FileFormatError, match="does not exist"):
        load_bag(tmp_path / "nothing", rec.cfg, _prior(rec))


def _read(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        channels = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        messages = [(ch.topic, msg.log_time, proto) for _, ch, msg, proto in reader.iter_decoded_messages()]
    return channels, messages


def test_the_mcap_of_a_mission_holds_the_documented_channels_and_the_missions_values(plaza):
    mission, record = plaza["mission"], plaza["record"]
    channels, messages = _read(plaza["mcap"])
    levels = sorted({c["level"] for c in record["level_closes"]})
    assert channels == {
        "/landsite/prior": "foxglove.Grid", "/landsite/camera/image": "foxglove.RawImage",
        "/landsite/camera/depth": "foxglove.RawImage",
        "/landsite/camera/calibration": "foxglove.CameraCalibration",
        "/landsite/tf": "foxglove.FrameTransform", "/landsite/pose": "foxglove.PoseInFrame",
        "/landsite/scene": "foxglove.SceneUpdate", "/landsite/decisions": "foxglove.Log",
        **{f"/landsite/{m}/level_{n}": "foxglove.Grid" for m in ("belief", "exceedance") for n in levels}}
    by = {}
    for topic, t, proto in messages:
        by.setdefault(topic, []).append((t, proto))
    # the captures: images and depth as flown, at the frames' times, with the camera's transform
    frames = [e for e in plaza["rec"].events if "frame" in e]
    assert len(by["/landsite/camera/image"]) == len(by["/landsite/tf"]) == len(frames)
    f0 = plaza["rec"].frame(frames[0])
    (t_img, img), (_, dep), (_, tf) = by["/landsite/camera/image"][0], by["/landsite/camera/depth"][0], \
        by["/landsite/tf"][0]
    assert t_img == round(f0.timestamp * 1e9) and img.encoding == "rgb8" and img.width == 640
    assert np.array_equal(np.frombuffer(img.data, np.uint8).reshape(480, 640, 3), f0.rgb)
    assert np.array_equal(np.frombuffer(dep.data, np.float32).reshape(480, 640), f0.depth, equal_nan=True)
    q = tf.rotation
    assert np.allclose(quaternion_matrix((q.w, q.x, q.y, q.z)), f0.t_world_camera[:3, :3], atol=1e-12)
    assert (tf.translation.x, tf.translation.y, tf.translation.z) == pytest.approx(f0.t_world_camera[:3, 3])
    # the maps after each close: Pr(K > kappa) exactly the mission's, E[K] the belief's at the end
    grids = [(topic, p) for topic, _, p in messages if topic.startswith("/landsite/exceedance/")]
    closes = record["level_closes"]
    assert [t for t, _ in grids] == [f"/landsite/exceedance/level_{c['level']}" for c in closes]
    g = mission.grid
    for (_, p), m in zip(grids, mission.level_maps, strict=True):
        assert p.column_count == g.cols and p.cell_size.x == g.cell_size and p.fields[0].name == "exceedance"
        assert (p.pose.position.x, p.pose.position.y) == (g.x0, g.y0)
        assert np.array_equal(np.frombuffer(p.data, np.float32).reshape(g.shape), m)
    last = by[f"/landsite/belief/level_{record['level_closes'][-1]['level']}"][-1][1]
    assert np.array_equal(np.frombuffer(last.data, np.float32).reshape(g.shape),
                          mission.belief.mean().astype(np.float32))
    # the decision log, and the scene: the path flown and the declared site
    logs = [p.message for _, p in by["/landsite/decisions"]]
    transitions = record["decisions"]["transitions"]
    assert len(logs) == len(transitions) and transitions[-1]["why"] in logs[-1]
    scenes = [{e.id: e for e in p.entities} for _, p in by["/landsite/scene"]]
    ents = max(scenes, key=lambda e: (len(e["trajectory"].lines[0].points), "site" in e))
    path = [(p.x, p.y, p.z) for p in ents["trajectory"].lines[0].points]
    assert path == [tuple(p[1:]) for p in record["trajectory"][:-1]]  # from the start, every leg flown
    cube = ents["site"].cubes[0]
    assert (cube.pose.position.x, cube.pose.position.y) == (record["site"]["x"], record["site"]["y"])
    assert f"{record['site']['score']:.4f}" in ents["site"].texts[0].text


def test_cli_replays_a_bag_and_writes_its_mcap(plaza, tmp_path, capsys):
    rec = plaza["rec"]
    write_bag(rec, tmp_path / "bag")
    conf = tmp_path / "c.toml"
    conf.write_text("[flight]\nnavigation_noise = false\n"
                    "[mission]\ndestination_x = 22.0\ndestination_y = 42.0\n")
    labels, heights = _prior(rec)
    argv = ["replay", "--bag", str(tmp_path / "bag"), "--prior", str(labels), "--dsm", str(heights),
            "--config", str(conf), "--out", str(tmp_path / "out"), "--mcap", str(tmp_path / "replay.mcap")]
    assert main(argv) == 0
    assert f"replayed {len([e for e in rec.events if 'frame' in e])} frames" in capsys.readouterr().out
    summary = json.loads((tmp_path / "out" / "replay.json").read_text())
    assert [c["level"] for c in summary["closes"]] == [c["level"] for c in plaza["record"]["level_closes"]]
    channels, _ = _read(tmp_path / "replay.mcap")
    assert {"/landsite/camera/image", "/landsite/prior"} <= set(channels)
    # a bag needs the prior map; a recording and a bag are not replayed at once
    assert main(["replay", "--bag", str(tmp_path / "bag"), "--out", str(tmp_path / "o2")]) == 2
    assert "--bag needs --prior" in capsys.readouterr().err
    assert main(["replay", str(rec.path), "--bag", str(tmp_path / "bag"), "--out", str(tmp_path / "o2")]) == 2
    assert "a RECORDING directory or --bag FILE" in capsys.readouterr().err
