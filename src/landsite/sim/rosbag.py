"""ROS 2 bags as recordings: a flight logged by ROS 2 replayed through the same sensing pipeline.

:func:`load_bag` reads a ROS 2 bag (the pure-Python ``rosbags``, ``pip install 'landsite[ros]'``; the
only module that imports it) into a :class:`BagRecording`, which :func:`landsite.sim.recording.replay`
replays as it replays a landsite recording. The topics and frames are the ``[bag]`` section's:

* ``bag.image_topic``: sensor_msgs/Image, ``rgb8`` or ``bgr8``;
* ``bag.depth_topic``: sensor_msgs/Image, planar depth registered to the image, ``32FC1`` (m) or
  ``16UC1`` (mm, so at most 65.535 m); 0, NaN and inf are no hit. Each image takes the depth
  image whose header stamp is nearest, within ``bag.max_skew_s``; an image without one is left out
  (with a notice);
* ``bag.camera_info_topic``: sensor_msgs/CameraInfo, its K (fx, fy, cx, cy; the image is
  undistorted), the latest at or before each image;
* the camera's pose: ``bag.camera_frame`` (optical axes: x right, y down, z along the view, as
  landsite's camera) in ``bag.world_frame`` (ENU metres in the prior map's grid) through any chain
  of tf2_msgs/TFMessage transforms on ``/tf`` and ``/tf_static``, each link the latest at or before
  the image (a static one at any time); without that chain, ``bag.pose_topic`` (geometry_msgs/
  PoseStamped or nav_msgs/Odometry of the FLU body in the world frame, nearest within
  ``bag.max_skew_s``) through the nadir mount. The frame's body pose is the pose topic's, or the
  camera's through the nadir mount;
* ``bag.close_topic``: std_msgs/UInt8, a 1-based level the mission closed then. A bag without them
  (``closes_recorded`` false) closes a level when its frames move to another, and the last at the
  end.

The configuration and the prior map are not in a bag: the replay's ``--config`` and ``--prior``.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from landsite.config import Config
from landsite.errors import FileFormatError, InputError, LandsiteError, require
from landsite.prior import read_prior_map
from landsite.sensing.camera import BodyPose, Frame, Intrinsics, Mount, camera_to_world
from landsite.sim.ned import pose_from_rotation, quaternion_matrix
from landsite.sim.recording import Recording

highlevel = require("rosbags.highlevel", "ros")
typesys = require("rosbags.typesys", "ros")

#: The message types read, by what they hold.
IMAGE, CAMERA_INFO, TF, UINT8 = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo",
                                 "tf2_msgs/msg/TFMessage", "std_msgs/msg/UInt8")
POSES = ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry")
#: The typestore of bags that carry no message definitions.
DEFAULT_STORE = typesys.Stores.ROS2_HUMBLE


def _seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _transform(translation, rotation) -> np.ndarray:
    """A 4 x 4 rigid transform from a geometry_msgs translation and (x, y, z, w) rotation."""
    t = np.eye(4)
    t[:3, :3] = quaternion_matrix((rotation.w, rotation.x, rotation.y, rotation.z))
    t[:3, 3] = (translation.x, translation.y, translation.z)
    return t


def _nearest(stamps: np.ndarray, t: float, skew: float) -> int | None:
    """Index of the stamp nearest ``t`` within ``skew`` s, or None."""
    if stamps.size == 0:
        return None
    n = int(np.argmin(np.abs(stamps - t)))
    return n if abs(stamps[n] - t) <= skew else None


@dataclass
class _TfTree:
    """Transforms by child frame: (stamps, parents, 4 x 4 parent_T_child), static ones apart."""

    dynamic: dict[str, list[tuple[float, str, np.ndarray]]] = field(default_factory=dict)
    static: dict[str, tuple[str, np.ndarray]] = field(default_factory=dict)

    def add(self, msg, static: bool) -> None:
        for tr in msg.transforms:
            t = _transform(tr.transform.translation, tr.transform.rotation)
            if static:
                self.static[tr.child_frame_id] = (tr.header.frame_id, t)
            else:
                self.dynamic.setdefault(tr.child_frame_id, []).append((_seconds(tr.header.stamp),
                                                                       tr.header.frame_id, t))

    def lookup(self, world: str, child: str, t: float, skew: float) -> np.ndarray | None:
        """world_T_child at ``t`` s through the chain of parents, or None when the chain breaks."""
        out = np.eye(4)
        seen = set()
        while child != world:
            if child in seen:
                return None
            seen.add(child)
            if child in self.static:
                parent, link = self.static[child]
            else:
                links = [x for x in self.dynamic.get(child, []) if x[0] <= t + skew]
                if not links:
                    return None
                _, parent, link = max(links, key=lambda x: x[0])
            out = link @ out
            child = parent
        return out


@dataclass
class BagRecording(Recording):
    """A ROS 2 bag read as a recording (:func:`load_bag`): its frame events name the bag messages of
    their image and depth, and their camera transform and body pose."""

    bag: Path | None = None
    typestore: object = None

    def where(self, event: dict) -> str:
        """Where ``event`` lies: the bag and its image's time."""
        return f"bag {str(self.bag)!r}, image at {event.get('timestamp', 0.0):.6f} s"

    def _message(self, reader, topic: str, bag_ns: int):
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _, raw in reader.messages(connections=conns, start=bag_ns, stop=bag_ns + 1):
            return reader.deserialize(raw, conn.msgtype)
        raise FileFormatError(f"bag {str(self.bag)!r} has no {topic} message at {bag_ns} ns any more")

    def frame(self, event: dict) -> Frame:
        """The Frame of a frame event (its image and depth read from the bag)."""
        bc = self.cfg.bag
        try:
            with highlevel.AnyReader([self.bag], default_typestore=self.typestore) as reader:
                rgb = image_rgb(self._message(reader, bc.image_topic, event["image_ns"]))
                depth = image_depth(self._message(reader, bc.depth_topic, event["depth_ns"]))
            return Frame(rgb=rgb, depth=depth, t_world_camera=event["t_world_camera"],
                         intrinsics=event["intrinsics"], timestamp=event["timestamp"],
                         altitude=event["altitude"], pose=BodyPose(**event["pose"]), mount=Mount(),
                         frame_id=event["frame"])
        except LandsiteError as exc:
            raise FileFormatError(f"{self.where(event)}: {exc}") from None


def image_rgb(msg) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a sensor_msgs/Image in ``rgb8`` or ``bgr8``."""
    if msg.encoding not in ("rgb8", "bgr8"):
        raise FileFormatError(f"image encoding {msg.encoding!r} is not rgb8 or bgr8")
    rows = np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)
    img = rows[:, :3 * msg.width].reshape(msg.height, msg.width, 3)
    return np.ascontiguousarray(img if msg.encoding == "rgb8" else img[..., ::-1])


def image_depth(msg) -> np.ndarray:
    """(H, W) float32 planar depth (m, NaN no hit) of a sensor_msgs/Image in ``32FC1`` (m) or
    ``16UC1`` (mm)."""
    kinds = {"32FC1": (np.float32, 1.0), "16UC1": (np.uint16, 1e-3)}
    if msg.encoding not in kinds:
        raise FileFormatError(f"depth encoding {msg.encoding!r} is not 32FC1 or 16UC1")
    kind, scale = kinds[msg.encoding]
    dtype = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
    rows = np.frombuffer(np.asarray(msg.data, dtype=np.uint8).tobytes(), dtype=dtype)
    d = rows.reshape(msg.height, msg.step // dtype.itemsize)[:, :msg.width].astype(np.float32)
    d *= np.float32(scale)
    d[~np.isfinite(d) | (d <= 0)] = np.nan
    return d


def _intrinsics(info) -> Intrinsics:
    k = np.asarray(info.k, dtype=np.float64)
    return Intrinsics(float(k[0]), float(k[4]), float(k[2]), float(k[5]), int(info.width), int(info.height))


def load_bag(path: str | os.PathLike, cfg: Config, prior) -> BagRecording:
    """Read the ROS 2 bag at ``path`` (its folder, or an .mcap / .db3 of it) with ``cfg``'s ``[bag]``
    topics; ``prior`` = (labels, heights or None) raster files of the prior map.

    Raises :class:`FileFormatError` naming the bag and what is missing or malformed: no such bag, a
    topic the bag lacks, an image without intrinsics or camera pose, an unknown encoding.
    """
    if not isinstance(cfg, Config):
        raise InputError(f"cfg must be a landsite Config, got {type(cfg).__name__}")
    path = Path(path)
    if not path.exists():
        raise FileFormatError(f"bag {str(path)!r} does not exist")
    bc = cfg.bag
    labels, heights = prior
    prior_map = read_prior_map(labels, heights, cell_size=cfg.grid.cell_size)
    store = typesys.get_typestore(DEFAULT_STORE)
    try:
        with highlevel.AnyReader([path], default_typestore=store) as reader:
            index = _index(reader, bc, path)
    except (OSError, ValueError, KeyError) as exc:  # rosbags' own errors are ValueErrors / KeyErrors
        raise FileFormatError(f"bag {str(path)!r} cannot be read: {type(exc).__name__}: {exc}") from None
    events = _events(index, bc, path)
    closes = [{"close": lv, "_ns": ns} for ns, lv in index["closes"]]
    ordered = sorted(events + closes, key=lambda e: (e["_ns"], "close" in e))
    for n, ev in enumerate(ordered, start=1):
        ev["_line"] = n
    header = next(ev["intrinsics"] for ev in events) if events else None
    if header is None:
        raise FileFormatError(f"bag {str(path)!r} holds no image of {bc.image_topic!r} with its depth, "
                              "intrinsics and camera pose")
    return BagRecording(path=path, cfg=cfg, prior=prior_map, intrinsics=header, events=ordered,
                        closes_recorded=bool(closes), bag=path, typestore=store)


def _index(reader, bc, path: Path) -> dict:
    """One pass over the bag: stamps of the images and depth images, the intrinsics, TF, poses and
    closes."""
    topics = {c.topic: c.msgtype for c in reader.connections}
    for topic, kind in ((bc.image_topic, IMAGE), (bc.depth_topic, IMAGE),
                        (bc.camera_info_topic, CAMERA_INFO)):
        if topics.get(topic) != kind:
            raise FileFormatError(f"bag {str(path)!r} has no {kind} topic {topic!r} (bag.*_topic; it has "
                                  f"{', '.join(sorted(topics)) or 'none'})")
    if bc.pose_topic and topics.get(bc.pose_topic) not in POSES:
        raise FileFormatError(f"bag {str(path)!r} has no PoseStamped or Odometry topic {bc.pose_topic!r} "
                              "(bag.pose_topic)")
    wanted = {bc.image_topic, bc.depth_topic, bc.camera_info_topic, "/tf", "/tf_static", bc.pose_topic,
              bc.close_topic}
    index = {"images": [], "depths": [], "infos": [], "poses": [], "closes": [], "tf": _TfTree()}
    conns = [c for c in reader.connections if c.topic in wanted]
    for conn, bag_ns, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, conn.msgtype)
        if conn.topic == bc.image_topic:
            index["images"].append((_seconds(msg.header.stamp), bag_ns))
        elif conn.topic == bc.depth_topic:
            index["depths"].append((_seconds(msg.header.stamp), bag_ns))
        elif conn.topic == bc.camera_info_topic:
            index["infos"].append((_seconds(msg.header.stamp), _intrinsics(msg)))
        elif conn.msgtype == TF:
            index["tf"].add(msg, static=conn.topic == "/tf_static")
        elif conn.topic == bc.pose_topic:
            pose = msg.pose.pose if conn.msgtype == POSES[1] else msg.pose
            index["poses"].append((_seconds(msg.header.stamp), _transform(pose.position, pose.orientation)))
        elif conn.topic == bc.close_topic and conn.msgtype == UINT8:
            index["closes"].append((bag_ns, int(msg.data)))
    return index


def _events(index: dict, bc, path: Path) -> list[dict]:
    """The frame events: each image with its depth, intrinsics, camera transform and body pose."""
    depth_t = np.array([t for t, _ in index["depths"]])
    pose_t = np.array([t for t, _ in index["poses"]])
    infos = index["infos"]
    events, unmatched = [], 0
    for t, bag_ns in index["images"]:
        d = _nearest(depth_t, t, bc.max_skew_s)
        if d is None:
            unmatched += 1
            continue
        info = [k for ti, k in infos if ti <= t + bc.max_skew_s]
        if not info:
            raise FileFormatError(f"bag {str(path)!r}: the image at {t:.6f} s has no CameraInfo on "
                                  f"{bc.camera_info_topic!r} before it")
        p = _nearest(pose_t, t, bc.max_skew_s)
        body = None if p is None else index["poses"][p][1]
        t_wc = index["tf"].lookup(bc.world_frame, bc.camera_frame, t, bc.max_skew_s)
        mount = Mount()
        if t_wc is None and body is not None:
            t_wc = camera_to_world(pose_from_rotation(body[:3, 3], body[:3, :3]), mount)
        if t_wc is None:
            raise FileFormatError(f"bag {str(path)!r}: the image at {t:.6f} s has no camera pose: no TF from "
                                  f"{bc.world_frame!r} to {bc.camera_frame!r} and no bag.pose_topic message "
                                  f"within {bc.max_skew_s:g} s")
        if body is None:  # the body through the nadir mount
            r_wb = t_wc[:3, :3] @ mount.rotation.T
            body = np.eye(4)
            body[:3, :3], body[:3, 3] = r_wb, t_wc[:3, 3] - r_wb @ np.asarray(mount.offset)
        events.append({"frame": len(events), "timestamp": t, "image_ns": bag_ns,
                       "depth_ns": index["depths"][d][1], "intrinsics": info[-1], "t_world_camera": t_wc,
                       "altitude": float(t_wc[2, 3]), "_ns": bag_ns,
                       "pose": pose_from_rotation(body[:3, 3], body[:3, :3]).as_dict()})
    if unmatched:
        warnings.warn(f"bag {str(path)!r}: {unmatched} of {len(index['images'])} images have no depth image "
                      f"within bag.max_skew_s = {bc.max_skew_s:g} s and are left out", stacklevel=2)
    return events
