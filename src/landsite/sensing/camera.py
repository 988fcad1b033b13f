"""The one camera convention of landsite (see ``docs/conventions.md``).

* World {W}: ENU, metres, ground at z = 0.
* Body {B}: x forward, y left, z up (FLU). Body attitude is yaw, pitch, roll applied Z-Y-X
  (intrinsic): R_WB = Rz(yaw) Ry(pitch) Rx(roll). yaw = 0 points body x east; yaw grows
  counter-clockwise seen from above (towards north).
* Camera {C}: OpenCV axes, x right, y down, z along the optical axis. The *nadir mount* looks
  straight down with the top of the image towards the body's forward direction:
  x_C = -y_B, y_C = -x_B, z_C = -z_B. A mount may add its own yaw, pitch, roll (Z-Y-X, about the
  nadir mount's axes) and an offset of the camera centre in {B}.
* Pixels: (u, v) = (column, row); the centre of pixel (u, v) is at integer coordinates, so a centred
  principal point is cx = (W - 1) / 2, cy = (H - 1) / 2. fx = fy = (W / 2) / tan(HFOV / 2).
* Depth is planar: the distance along z_C (m); NaN where nothing was hit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from landsite.errors import GeometryError, InputError
from landsite.validate import finite_number as _finite
from landsite.validate import focal_from_hfov


def rot_x(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about x (3 x 3)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about y (3 x 3)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about z (3 x 3)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_zyx(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll): intrinsic Z-Y-X rotation (rad) -> 3 x 3 matrix."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


#: Columns are the camera axes of the nadir mount expressed in the body frame.
R_BODY_NADIR = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels; image size (width, height) in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, _finite(f"Intrinsics.{name}", getattr(self, name)))
        if self.fx <= 0 or self.fy <= 0:
            raise GeometryError(f"focal lengths must be > 0 px, got fx={self.fx}, fy={self.fy}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or v <= 0:
                raise GeometryError(f"Intrinsics.{name} must be a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov: float) -> Intrinsics:
        """Square-pixel intrinsics with a centred principal point from the HFOV (rad)."""
        f = focal_from_hfov(width, height, hfov)
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)

    @property
    def matrix(self) -> np.ndarray:
        """The 3 x 3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov(self) -> float:
        """Horizontal field of view (rad)."""
        return 2.0 * math.atan((self.width / 2.0) / self.fx)

    def gsd(self, distance: float) -> float:
        """Ground sample distance (m / px) at ``distance`` m along the axis of a nadir camera."""
        return distance / self.fx

    def as_dict(self) -> dict:
        """fx, fy, cx, cy, width, height as a plain dict (for frame.json)."""
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height}


@dataclass(frozen=True)
class BodyPose:
    """Body position (m, ENU) and attitude (rad, Z-Y-X: yaw, pitch, roll)."""

    x: float
    y: float
    z: float
    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x", "y", "z", "yaw", "pitch", "roll"):
            object.__setattr__(self, name, _finite(f"BodyPose.{name}", getattr(self, name)))

    @property
    def position(self) -> np.ndarray:
        """(3,) position in metres."""
        return np.array([self.x, self.y, self.z])

    @property
    def rotation(self) -> np.ndarray:
        """R_WB (3 x 3)."""
        return euler_zyx(self.yaw, self.pitch, self.roll)

    def as_dict(self) -> dict:
        """x, y, z (m), yaw, pitch, roll (rad) as a plain dict."""
        return {k: getattr(self, k) for k in ("x", "y", "z", "yaw", "pitch", "roll")}


@dataclass(frozen=True)
class Mount:
    """Camera mount on the body: angles (rad, Z-Y-X about the nadir mount's axes) and offset (m, {B})."""

    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("yaw", "pitch", "roll"):
            object.__setattr__(self, name, _finite(f"Mount.{name}", getattr(self, name)))
        if len(self.offset) != 3:
            raise InputError(f"Mount.offset must have 3 components, got {self.offset!r}")
        object.__setattr__(self, "offset", tuple(_finite("Mount.offset", v) for v in self.offset))

    @property
    def rotation(self) -> np.ndarray:
        """R_BC (3 x 3): camera axes in the body frame."""
        return R_BODY_NADIR @ euler_zyx(self.yaw, self.pitch, self.roll)

    def as_dict(self) -> dict:
        """yaw, pitch, roll (rad) and offset (m) as a plain dict."""
        return {"yaw": self.yaw, "pitch": self.pitch, "roll": self.roll,
                "offset": list(self.offset)}


def camera_to_world(pose: BodyPose, mount: Mount = Mount()) -> np.ndarray:
    """Body pose + mount -> T_WC (4 x 4): maps camera coordinates to world coordinates."""
    r_wb = pose.rotation
    t = np.eye(4)
    t[:3, :3] = r_wb @ mount.rotation
    t[:3, 3] = pose.position + r_wb @ np.asarray(mount.offset)
    return t


def check_transform(t_wc: np.ndarray) -> np.ndarray:
    """Validate a 4 x 4 rigid transform (finite, orthonormal rotation, det +1); return float64."""
    t = np.asarray(t_wc, dtype=np.float64)
    if t.shape != (4, 4):
        raise InputError(f"camera-to-world transform must be 4 x 4, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        idx = tuple(int(k) for k in np.argwhere(~np.isfinite(t))[0])
        raise InputError(f"camera-to-world transform holds {t[idx]} at index {idx}")
    r = t[:3, :3]
    ortho = float(np.abs(r.T @ r - np.eye(3)).max())
    det = float(np.linalg.det(r))
    if ortho > 1e-6 or det < 0:
        raise InputError(f"camera-to-world rotation is not a proper rotation matrix "
                         f"(max |R^T R - I| = {ortho:.3g}, det = {det:.6g})")
    if not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0]):
        raise InputError(f"camera-to-world last row must be [0, 0, 0, 1], got {t[3].tolist()}")
    return t


def project(points_w: np.ndarray, t_wc: np.ndarray, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """World points (..., 3) m -> pixel coordinates (..., 2) (u, v) and planar depth (...,) m.

    Points behind the camera (depth <= 0) get NaN pixel coordinates and their (non-positive) depth.
    """
    p = np.asarray(points_w, dtype=np.float64)
    if p.shape[-1] != 3:
        raise InputError(f"points must have a last axis of 3, got shape {p.shape}")
    r, t = t_wc[:3, :3], t_wc[:3, 3]
    pc = (p - t) @ r  # R^T (p - t), row-vector form
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(z > 0, k.fx * pc[..., 0] / z + k.cx, np.nan)
        v = np.where(z > 0, k.fy * pc[..., 1] / z + k.cy, np.nan)
    return np.stack([u, v], axis=-1), z


def pixel_rays(k: Intrinsics) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions scaled to unit planar depth: ((u-cx)/fx, (v-cy)/fy, 1)."""
    u = (np.arange(k.width) - k.cx) / k.fx
    v = (np.arange(k.height) - k.cy) / k.fy
    rays = np.empty((k.height, k.width, 3))
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays[..., 2] = 1.0
    return rays


def back_project(u, v, depth, t_wc: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Pixels (u, v) with planar depth (m) -> world points (..., 3) m; NaN depth gives NaN points."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    d = np.asarray(depth, dtype=np.float64)
    pc = np.stack(np.broadcast_arrays((u - k.cx) / k.fx * d, (v - k.cy) / k.fy * d, d), axis=-1)
    return pc @ t_wc[:3, :3].T + t_wc[:3, 3]


def back_project_image(depth: np.ndarray, t_wc: np.ndarray, k: Intrinsics) -> np.ndarray:
    """A whole (H, W) planar depth image -> (H, W, 3) world points (m); NaN where depth is NaN."""
    d = np.asarray(depth, dtype=np.float64)
    if d.shape != (k.height, k.width):
        raise InputError(f"depth has shape {d.shape}, expected {(k.height, k.width)}")
    pc = pixel_rays(k) * d[..., None]
    return pc @ t_wc[:3, :3].T + t_wc[:3, 3]


@dataclass(frozen=True, eq=False)
class Frame:
    """One RGB-D capture. No truth: labels and class coverage come only from ``simulator.truth``.

    Attributes
    ----------
    rgb : (H, W, 3) uint8
    depth : (H, W) float32, planar depth in metres, NaN where nothing was hit
    t_world_camera : (4, 4) float64 camera-to-world transform of this exact capture
    intrinsics : :class:`Intrinsics`
    timestamp : float, seconds since the mission start
    altitude : float, metres above the ground (z of the camera centre, from navigation; the sensing
        takes the ground from the frame's own depth instead, :func:`landsite.sensing.ground.frame_ground`)
    pose : :class:`BodyPose` (navigation estimate; metadata)
    mount : :class:`Mount` (metadata)
    frame_id : int, index of the capture within its mission
    """

    rgb: np.ndarray
    depth: np.ndarray
    t_world_camera: np.ndarray
    intrinsics: Intrinsics
    timestamp: float
    altitude: float
    pose: BodyPose
    mount: Mount = field(default_factory=Mount)
    frame_id: int = 0

    def __post_init__(self) -> None:
        k = self.intrinsics
        rgb = np.asarray(self.rgb)
        if rgb.dtype != np.uint8 or rgb.shape != (k.height, k.width, 3):
            raise InputError(
                f"Frame.rgb must be uint8 of shape {(k.height, k.width, 3)}, "
                f"got {rgb.dtype} {rgb.shape}"
            )
        depth = np.asarray(self.depth)
        if depth.dtype != np.float32 or depth.shape != (k.height, k.width):
            raise InputError(
                f"Frame.depth must be float32 of shape {(k.height, k.width)}, "
                f"got {depth.dtype} {depth.shape}"
            )
        bad = depth <= 0
        if bad.any():
            r, c = (int(k) for k in np.argwhere(bad)[0])
            raise InputError(f"Frame.depth must be > 0 m where valid (NaN marks no hit), got "
                             f"{float(depth[r, c])!r} at row {r}, column {c}")
        object.__setattr__(self, "t_world_camera", check_transform(self.t_world_camera))
        object.__setattr__(self, "timestamp", _finite("Frame.timestamp", self.timestamp))
        object.__setattr__(self, "altitude", _finite("Frame.altitude", self.altitude))

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in pixels."""
        return (self.intrinsics.height, self.intrinsics.width)

    def metadata(self) -> dict:
        """Pose, transform and intrinsics as plain JSON-able data (frame.json)."""
        return {
            "frame_id": self.frame_id,
            "timestamp": self.timestamp,
            "altitude": self.altitude,
            "pose": self.pose.as_dict(),
            "mount": self.mount.as_dict(),
            "t_world_camera": self.t_world_camera.tolist(),
            "intrinsics": self.intrinsics.as_dict(),
        }
