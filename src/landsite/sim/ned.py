"""NED frames (AirSim, MAVLink) and landsite's conventions: the one place they are converted (and
the quaternion <-> rotation matrix conversions every adapter uses, ROS 2 bags and MCAP included).

AirSim and MAVLink autopilots share one set of conventions, all different from landsite's
(``docs/conventions.md``, section "NED frames"):

* **World**: local NED -- x north, y east, z down, metres -- from an origin (AirSim: the vehicle's
  start; MAVLink: the autopilot's local origin) that lies at ``origin`` in landsite's ENU world::

      p_ENU = origin + M p_NED,    M = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]   (M = M^T = M^-1)

* **Body**: FRD -- x forward, y right, z down. landsite's body is FLU: ``R_WB = M R_NED,FRD F`` with
  F = diag(1, -1, -1).
* **Heading**: NED yaw psi grows clockwise from north; landsite's yaw grows counter-clockwise from
  east: ``psi = pi/2 - yaw``.
* **Camera**: an AirSim camera's own axes are x along the optical axis, y right, z down; OpenCV's
  are x right, y down, z along the axis, so ``R_WC = M R_NED,cam A`` with the columns of A
  (OpenCV's axes in AirSim's camera axes) (0, 1, 0), (0, 0, 1), (1, 0, 0).
* **Quaternions** are (w, x, y, z), Hamilton, rotating body (or camera) coordinates into NED. AirSim's
  Python ``Quaternionr(x, y, z, w)`` constructor puts w last: pass the named fields, never the
  constructor's order.

>>> frame = NedFrame((50.0, 20.0, 0.0))
>>> frame.to_enu([10.0, -5.0, -30.0]).tolist()        # 10 m north, 5 m west, 30 m up
[45.0, 30.0, 30.0]
>>> t = frame.camera_to_world([0.0, 0.0, -100.0], quaternion_from_euler_ned(0.0, -math.pi / 2, 0.0))
>>> (np.round(t[:3, :3], 6) + 0.0).tolist()          # nadir: image right = east, image down = south
[[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from landsite.errors import InputError
from landsite.sensing.camera import BodyPose
from landsite.validate import finite_number, finite_vector

#: NED <-> ENU axis swap (its own inverse).
M = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: FRD body axes -> FLU body axes.
F = np.diag([1.0, -1.0, -1.0])
#: Columns: OpenCV's camera axes (x right, y down, z optical) in AirSim's camera axes.
A = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def quaternion_matrix(q) -> np.ndarray:
    """(w, x, y, z) unit quaternion -> 3 x 3 rotation matrix; it is normalised first.

    Raises :class:`InputError` for a quaternion that is not 4 finite numbers or has (near) zero norm.
    """
    try:
        v = np.asarray(q, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"quaternion (w, x, y, z) must be 4 numbers, got {q!r}") from None
    if v.shape != (4,) or not np.all(np.isfinite(v)):
        raise InputError(f"quaternion (w, x, y, z) must be 4 finite numbers, got {q!r}")
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise InputError(f"quaternion (w, x, y, z) {v.tolist()} has zero norm")
    w, x, y, z = v / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_quaternion(r) -> tuple[float, float, float, float]:
    """3 x 3 rotation matrix -> (w, x, y, z) unit quaternion with w >= 0 (the inverse of
    :func:`quaternion_matrix`; Shepperd's method, from the largest of the four squares)."""
    m = np.asarray(r, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise InputError(f"a rotation matrix must be 3 x 3 finite numbers, got shape {m.shape}")
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    squares = [1 + tr, 1 + 2 * m[0, 0] - tr, 1 + 2 * m[1, 1] - tr, 1 + 2 * m[2, 2] - tr]
    k = int(np.argmax(squares))
    s = 2.0 * math.sqrt(max(squares[k], 0.0))
    if k == 0:
        q = (s / 4, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif k == 1:
        q = ((m[2, 1] - m[1, 2]) / s, s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif k == 2:
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s)
    else:
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4)
    sign = -1.0 if q[0] < 0 else 1.0
    return tuple(float(sign * v) for v in q)


def pose_from_rotation(position, r_wb) -> BodyPose:
    """landsite's :class:`BodyPose` of a body at ENU ``position`` (3,) m whose FLU axes are the columns
    of ``r_wb`` (3 x 3, in the ENU world): yaw, pitch, roll Z-Y-X."""
    p = finite_vector("body position", position, 3)
    r = np.asarray(r_wb, dtype=np.float64)
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    return BodyPose(float(p[0]), float(p[1]), float(p[2]), yaw=math.atan2(r[1, 0], r[0, 0]), pitch=pitch,
                    roll=math.atan2(r[2, 1], r[2, 2]))


def quaternion_from_euler_ned(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll) in NED (rad; yaw clockwise from north seen from
    above, pitch nose up, roll right side down): how AirSim and MAVLink state attitudes."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def yaw_to_ned(yaw: float) -> float:
    """landsite yaw (rad, counter-clockwise from east) -> NED yaw (rad, clockwise from north), in
    (-pi, pi]."""
    psi = math.pi / 2 - finite_number("yaw (rad)", yaw)
    return math.atan2(math.sin(psi), math.cos(psi))


def yaw_from_ned(psi: float) -> float:
    """NED yaw (rad, clockwise from north) -> landsite yaw (rad, counter-clockwise from east), in
    (-pi, pi]."""
    yaw = math.pi / 2 - finite_number("NED yaw (rad)", psi)
    return math.atan2(math.sin(yaw), math.cos(yaw))


@dataclass(frozen=True)
class NedFrame:
    """A local NED frame whose origin lies at ``origin`` (x, y, z) m of landsite's ENU world."""

    origin: tuple[float, float, float]

    def __post_init__(self) -> None:
        o = finite_vector("NED origin", self.origin, 3)
        object.__setattr__(self, "origin", tuple(float(v) for v in o))

    def to_enu(self, p_ned) -> np.ndarray:
        """(..., 3) NED points (m) -> (..., 3) ENU points (m)."""
        return np.asarray(p_ned, dtype=np.float64) @ M.T + np.asarray(self.origin)

    def to_ned(self, p_enu) -> np.ndarray:
        """(..., 3) ENU points (m) -> (..., 3) NED points (m)."""
        return (np.asarray(p_enu, dtype=np.float64) - np.asarray(self.origin)) @ M.T

    def camera_to_world(self, position_ned, q) -> np.ndarray:
        """An AirSim camera's pose (NED position (m), quaternion (w, x, y, z)) -> T_WC (4 x 4): ENU
        world, OpenCV camera axes."""
        t = np.eye(4)
        t[:3, :3] = M @ quaternion_matrix(q) @ A
        t[:3, 3] = self.to_enu(finite_vector("camera position (NED)", position_ned, 3))
        return t

    def body_pose(self, position_ned, q) -> BodyPose:
        """A vehicle's pose (NED position (m), FRD attitude quaternion (w, x, y, z)) -> landsite's
        :class:`BodyPose` (ENU position, FLU attitude as yaw, pitch, roll Z-Y-X)."""
        p = self.to_enu(finite_vector("vehicle position (NED)", position_ned, 3))
        return pose_from_rotation(p, M @ quaternion_matrix(q) @ F)
