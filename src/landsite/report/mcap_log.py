"""A mission as MCAP with Foxglove's schemas, to watch it in Foxglove (or any MCAP viewer).

:class:`McapLog` is a mission progress listener (``landsite fly --mcap FILE``; ``landsite replay
--mcap FILE`` feeds it the replayed frames and closes) that writes, with the ``foxglove-sdk``
(``pip install 'landsite[foxglove]'``; the only module that imports it), one MCAP file whose log
times are the mission clock (ns from its start):

* ``/landsite/prior`` (foxglove.Grid): the operator's prior labels, uint8 ``label``;
* ``/landsite/camera/image``, ``/landsite/camera/depth`` (foxglove.RawImage): each capture's image
  (``rgb8``) and planar depth (``32FC1``, m, NaN where nothing was hit);
* ``/landsite/camera/calibration`` (foxglove.CameraCalibration): its intrinsics (K, P; no distortion);
* ``/landsite/tf`` (foxglove.FrameTransform): ``world`` -> ``camera`` (OpenCV axes) at each capture;
* ``/landsite/pose`` (foxglove.PoseInFrame): the drone after each leg, in ``world``;
* ``/landsite/exceedance/level_N``, ``/landsite/belief/level_N`` (foxglove.Grid): Pr(K > kappa)
  (float32 ``exceedance``) and E[K] (float32 ``mean``) of every cell after each close of level N;
* ``/landsite/scene`` (foxglove.SceneUpdate): the path flown (entity ``trajectory``) and the declared
  site (entity ``site``, with its probability);
* ``/landsite/decisions`` (foxglove.Log): the planner's decisions, "from -> to (event): why".

The ``world`` frame is landsite's (ENU, metres, ``docs/conventions.md``); a grid's pose is its
south-west corner and its rows run north. The file is written beside its path and moved onto it
when the mission ends: an interrupted mission leaves no MCAP, and never a half-written one over a
good one.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

from landsite.errors import require
from landsite.files import atomic_path
from landsite.mission.events import (
    Captured,
    Decision,
    Ended,
    Landing,
    LevelDone,
    MissionEvent,
    Ready,
    Waypoint,
)
from landsite.sim.ned import matrix_quaternion

foxglove = require("foxglove", "foxglove")
fm = require("foxglove.messages", "foxglove")
fc = require("foxglove.channels", "foxglove")

WORLD, CAMERA = "world", "camera"


def _stamp(t: float):
    """Mission time ``t`` (s) -> a foxglove Timestamp."""
    ns = round(float(t) * 1e9)
    return fm.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _ns(t: float) -> int:
    return round(float(t) * 1e9)


def _vector(position):
    x, y, z = (float(v) for v in position)
    return fm.Vector3(x=x, y=y, z=z)


def _rotation(rotation):
    """A foxglove Quaternion of the rotation matrix ``rotation`` (identity if None)."""
    w, x, y, z = (1.0, 0.0, 0.0, 0.0) if rotation is None else matrix_quaternion(rotation)
    return fm.Quaternion(x=x, y=y, z=z, w=w)


def _pose(position, rotation=None):
    """A foxglove Pose at ``position`` (3,) m with the rotation matrix ``rotation`` (identity if None)."""
    return fm.Pose(position=_vector(position), orientation=_rotation(rotation))


def grid_message(layer: np.ndarray, grid, t: float, field: str):
    """A foxglove Grid of the (rows, cols) ``layer`` of ``grid`` (float32, or uint8 labels) at ``t`` s."""
    arr = np.ascontiguousarray(layer)
    kind = fm.PackedElementFieldNumericType.Uint8 if arr.dtype == np.uint8 else \
        fm.PackedElementFieldNumericType.Float32
    arr = arr if arr.dtype == np.uint8 else arr.astype(np.float32)
    return fm.Grid(timestamp=_stamp(t), frame_id=WORLD, pose=_pose((grid.x0, grid.y0, 0.0)),
                   column_count=grid.cols, cell_size=fm.Vector2(x=grid.cell_size, y=grid.cell_size),
                   row_stride=grid.cols * arr.itemsize, cell_stride=arr.itemsize,
                   fields=[fm.PackedElementField(name=field, offset=0, type=kind)], data=arr.tobytes())


class McapLog:
    """Writes a mission into the MCAP file ``path`` (see the module docstring); call it with the
    mission's progress events, then :meth:`close`.

    Parameters
    ----------
    path : path
        The MCAP file to write (replaced when the mission ends).
    kappa : float
        The threshold of the exceedance maps (for their field's meaning only).
    """

    def __init__(self, path: str | os.PathLike, kappa: float = 0.5) -> None:
        self.path, self.kappa = Path(path), float(kappa)
        self._stack = contextlib.ExitStack()
        self._context = foxglove.Context()
        self._writer = None
        self._channels: dict[str, object] = {}
        self._path: list[tuple[float, float, float]] = []
        self._site = None
        self._t = 0.0
        self.ended = False
        self.counts: dict[str, int] = {}

    def _channel(self, kind, topic: str):
        if topic not in self._channels:
            self._channels[topic] = kind(topic, context=self._context)
        return self._channels[topic]

    def _log(self, kind, topic: str, msg, t: float) -> None:
        self._channel(kind, topic).log(msg, log_time=_ns(t))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def start(self, grid, prior, intrinsics) -> None:
        """Open the file and write the prior map; ``grid`` is the belief grid, ``intrinsics`` the
        camera's."""
        tmp = self._stack.enter_context(atomic_path(self.path))
        self._writer = foxglove.open_mcap(tmp, allow_overwrite=True, context=self._context)
        self.grid, self.intrinsics = grid, intrinsics
        labels = np.asarray(prior.label, np.uint8)
        self._log(fc.GridChannel, "/landsite/prior", grid_message(labels, grid, 0.0, "label"), 0.0)

    def __call__(self, event: MissionEvent) -> None:
        if isinstance(event, Ready):
            sim = event.sim
            self.start(sim.grid, sim.prior_map(), sim.intrinsics)
            self._path.append(tuple(float(v) for v in sim.position))  # the path flown starts here
        elif isinstance(event, Captured):
            self.frame(event.frame)
        elif isinstance(event, Waypoint):
            self.waypoint(event.t, event.position)
        elif isinstance(event, LevelDone):
            self.level_closed(event.t, event.level + 1, event.exceedance, event.belief.mean())
        elif isinstance(event, Decision):
            self.decision(event)
        elif isinstance(event, Landing):
            self.site(event.t, event.x, event.y, event.p_footprint, event.size_m, event.p_clear)
        elif isinstance(event, Ended):
            self.ended = True

    def frame(self, frame) -> None:
        """A capture: its image, depth, calibration and camera transform at its timestamp."""
        t, k = frame.timestamp, frame.intrinsics
        self._t = max(self._t, t)
        h, w = frame.shape
        self._log(fc.RawImageChannel, "/landsite/camera/image",
                  fm.RawImage(timestamp=_stamp(t), frame_id=CAMERA, width=w, height=h, encoding="rgb8",
                              step=3 * w, data=np.ascontiguousarray(frame.rgb).tobytes()), t)
        self._log(fc.RawImageChannel, "/landsite/camera/depth",
                  fm.RawImage(timestamp=_stamp(t), frame_id=CAMERA, width=w, height=h, encoding="32FC1",
                              step=4 * w, data=np.ascontiguousarray(frame.depth, np.float32).tobytes()), t)
        self._log(fc.CameraCalibrationChannel, "/landsite/camera/calibration",
                  fm.CameraCalibration(timestamp=_stamp(t), frame_id=CAMERA, width=w, height=h,
                                       distortion_model="", D=[],
                                       K=[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
                                       R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                                       P=[k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]), t)
        t_wc = frame.t_world_camera
        self._log(fc.FrameTransformChannel, "/landsite/tf",
                  fm.FrameTransform(timestamp=_stamp(t), parent_frame_id=WORLD, child_frame_id=CAMERA,
                                    translation=_vector(t_wc[:3, 3]), rotation=_rotation(t_wc[:3, :3])), t)

    def waypoint(self, t: float, position) -> None:
        """The drone after a leg (``position`` (3,) m at ``t`` s): its pose, and the path so far."""
        self._t = max(self._t, t)
        self._path.append(tuple(float(v) for v in position))
        self._log(fc.PoseInFrameChannel, "/landsite/pose",
                  fm.PoseInFrame(timestamp=_stamp(t), frame_id=WORLD, pose=_pose(position)), t)
        self._scene(t)

    def level_closed(self, t: float, level: int, exceedance: np.ndarray, belief: np.ndarray) -> None:
        """The maps after a close of ``level`` (1-based) at ``t`` s: Pr(K > kappa) and E[K] per cell."""
        self._t = max(self._t, t)
        self._log(fc.GridChannel, f"/landsite/exceedance/level_{level}",
                  grid_message(exceedance, self.grid, t, "exceedance"), t)
        self._log(fc.GridChannel, f"/landsite/belief/level_{level}",
                  grid_message(belief, self.grid, t, "mean"), t)

    def decision(self, d: Decision) -> None:
        """A planner decision: from, event, to, why, at its time (the latest time logged if it has none)."""
        t = self._t if d.time_s is None else float(d.time_s)
        self._t = max(self._t, t)
        self._log(fc.LogChannel, "/landsite/decisions",
                  fm.Log(timestamp=_stamp(t), level=fm.LogLevel.Info, name="landsite.planner", file="",
                         line=0, message=f"{d.source} -> {d.target} ({d.event}): {d.why}"), t)

    def site(self, t: float, x: float, y: float, p_footprint: float | None, size_m: float,
             p_clear: float | None = None) -> None:
        """The declared site, a ``size_m`` m square centred at (x, y) m, with its P(touchdown footprint
        safe) and P(site clear) (None: declared without)."""
        self._site = (float(x), float(y), float(size_m), p_footprint, p_clear)
        self._scene(max(self._t, t))

    def _scene(self, t: float) -> None:
        entities = []
        if len(self._path) >= 2:
            entities.append(fm.SceneEntity(
                timestamp=_stamp(t), frame_id=WORLD, id="trajectory",
                lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=0.5,
                                        points=[fm.Point3(x=a, y=b, z=c) for a, b, c in self._path],
                                        color=fm.Color(r=0.1, g=0.3, b=1.0, a=1.0))]))
        if self._site is not None:
            x, y, size, foot, clear = self._site
            label = "site" + ("" if foot is None else f": P(touchdown footprint safe) {foot:.4f}") + (
                "" if clear is None else f", P(site clear) {clear:.4f}")
            entities.append(fm.SceneEntity(
                timestamp=_stamp(t), frame_id=WORLD, id="site",
                cubes=[fm.CubePrimitive(pose=_pose((x, y, 0.1)), size=fm.Vector3(x=size, y=size, z=0.2),
                                        color=fm.Color(r=0.0, g=0.8, b=0.2, a=0.6))],
                texts=[fm.TextPrimitive(pose=_pose((x, y, size)), billboard=True, font_size=14.0,
                                        scale_invariant=True, color=fm.Color(r=1.0, g=1.0, b=1.0, a=1.0),
                                        text=label)]))
        if entities:
            self._log(fc.SceneUpdateChannel, "/landsite/scene", fm.SceneUpdate(entities=entities), t)

    def close(self) -> None:
        """Finish the file: moved onto ``path`` if the mission ended, else removed."""
        if self._writer is None:
            return
        self._writer.close()
        self._writer = None
        if self.ended:
            self._stack.close()
        else:
            self._stack.__exit__(RuntimeError, RuntimeError("the mission did not end"), None)

