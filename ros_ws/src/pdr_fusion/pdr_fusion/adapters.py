"""Message adapters: small free functions between ROS messages (either flavour: rosbags
dataclasses offline, rclpy messages live; both are read by attribute) and the core's
plain values. Readers return None for a message the core must not see (a non-finite or
degenerate field); builders take a `MsgTypes`."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from indoorloc_core import msgs
from indoorloc_core.geometry import rotmat_from_quat, yaw_from_quat

from .fusion import Fix, VioPose

Vec3 = tuple[float, float, float]
FloatArray = NDArray[np.float64]

OK, WARN, ERROR, STALE = 0, 1, 2, 3


def _vec(v: Any) -> Vec3 | None:
    out = (float(v.x), float(v.y), float(v.z))
    return out if all(math.isfinite(c) for c in out) else None


def imu_sample(msg: Any) -> tuple[Vec3, Vec3 | None] | None:
    """(specific force m/s^2, angular rate rad/s or None when the message says there is
    no gyro: angular_velocity_covariance[0] == -1) of a sensor_msgs/Imu; None if a value
    the core would use is not finite."""
    accel = _vec(msg.linear_acceleration)
    if accel is None:
        return None
    cov = msg.angular_velocity_covariance
    if len(cov) and float(cov[0]) == -1.0:
        return accel, None
    gyro = _vec(msg.angular_velocity)
    if gyro is None:
        return None
    return accel, gyro


def mag_sample(msg: Any) -> Vec3 | None:
    """The field (tesla, body frame) of a sensor_msgs/MagneticField; None if not finite
    or zero."""
    f = _vec(msg.magnetic_field)
    if f is None or f == (0.0, 0.0, 0.0):
        return None
    return f


def axis_azimuth(quat: Sequence[float], axis_b: Vec3) -> float:
    """Azimuth (rad) of the horizontal projection of body axis `axis_b` under the
    orientation `quat` (x, y, z, w); the ZYX yaw where that axis is (nearly) vertical."""
    r = rotmat_from_quat(quat)
    a = r @ np.asarray(axis_b)
    if math.hypot(float(a[0]), float(a[1])) < 0.3:
        return yaw_from_quat(*quat)
    return math.atan2(float(a[1]), float(a[0]))


def vio_pose(t_ns: int, msg: Any, axis_b: Vec3) -> VioPose | None:
    """A nav_msgs/Odometry of /vio/odom as a `VioPose`; None if not finite or the
    quaternion is zero."""
    p = _vec(msg.pose.pose.position)
    o = msg.pose.pose.orientation
    q = (float(o.x), float(o.y), float(o.z), float(o.w))
    if p is None or not all(math.isfinite(c) for c in q):
        return None
    n = math.sqrt(sum(c * c for c in q))
    if n < 1e-9:
        return None
    q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
    cov = np.asarray(msg.pose.covariance, float).reshape(-1)
    sig = 0.0
    if cov.size == 36 and math.isfinite(cov[0]) and math.isfinite(cov[7]):
        sig = math.sqrt(max(float(cov[0]), float(cov[7]), 0.0))
    return VioPose(t_ns, p[0], p[1], p[2], yaw_from_quat(*q), axis_azimuth(q, axis_b), sig)


def vio_quat(msg: Any) -> tuple[float, float, float, float]:
    """Unit orientation quaternion (x, y, z, w) of an Odometry (checked by `vio_pose`)."""
    o = msg.pose.pose.orientation
    q = np.array([o.x, o.y, o.z, o.w], float)
    q /= np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def vio_tilt_var(msg: Any) -> float:
    """The larger of the roll and pitch variances VIO reports (rad^2), (2 deg)^2 if
    absent or unusable."""
    cov = np.asarray(msg.pose.covariance, float).reshape(-1)
    if cov.size == 36:
        v = max(float(cov[21]), float(cov[28]))
        if math.isfinite(v) and v > 0.0:
            return v
    return math.radians(2.0) ** 2


def fix_from_msg(t_ns: int, msg: Any, expected_frame: str = "map") -> tuple[Fix | None, str]:
    """A geometry_msgs/PoseWithCovarianceStamped fix as a `Fix`, or (None, reason): not
    finite, in another frame, or a position covariance that is not a real estimate (not
    positive definite). Yaw counts only with a finite positive variance (cov[35]) below
    pi^2, with its cross terms to x and y (cov[5], cov[11]); z only with a finite positive
    cov[14]."""
    frame = str(msg.header.frame_id)
    if frame and frame.lstrip("/") != expected_frame:
        return None, f"frame_id {frame!r}, expected {expected_frame!r}"
    p = _vec(msg.pose.pose.position)
    o = msg.pose.pose.orientation
    q = (float(o.x), float(o.y), float(o.z), float(o.w))
    if p is None:
        return None, "position not finite"
    cov = np.asarray(msg.pose.covariance, float).reshape(-1)
    if cov.size != 36:
        return None, "covariance is not 6x6"
    c = cov.reshape(6, 6)
    cxy = c[:2, :2]
    if not np.all(np.isfinite(cxy)):
        return None, "position covariance not finite"
    cxy = 0.5 * (cxy + cxy.T)
    if float(np.linalg.eigvalsh(cxy).min()) <= 0.0:
        return None, "position covariance not positive definite"
    yaw_var = float(c[5, 5])
    yaw = 0.0
    qn = math.sqrt(sum(v * v for v in q)) if all(math.isfinite(v) for v in q) else 0.0
    if qn > 1e-9 and math.isfinite(yaw_var) and 0.0 < yaw_var < math.pi**2:
        yaw = yaw_from_quat(*(v / qn for v in q))
    else:
        yaw_var = math.inf
    z_var = float(c[2, 2])
    if not (math.isfinite(z_var) and z_var > 0.0):
        z_var = math.inf
    cross = 0.5 * (c[0:2, 5] + c[5, 0:2])  # cov(x, yaw), cov(y, yaw)
    c_xy_yaw = cross.copy() if math.isfinite(yaw_var) and np.all(np.isfinite(cross)) else None
    return Fix(t_ns, p[0], p[1], p[2], yaw, cxy.copy(), yaw_var, z_var, c_xy_yaw), ""


# ------------------------------------------------------------------------ builders
def quat_multiply(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product a * b of quaternions (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def pose_cov6(cov_xyyaw: FloatArray, z_var: float, tilt_var: float) -> FloatArray:
    """6x6 pose covariance (x, y, z, roll, pitch, yaw) from the 3x3 (x, y, yaw) one."""
    out = np.zeros((6, 6))
    idx = [0, 1, 5]
    out[np.ix_(idx, idx)] = cov_xyyaw
    out[2, 2] = z_var
    out[3, 3] = out[4, 4] = tilt_var
    return out


def odometry(stamp_ns: int, frame: str, child: str, xyz: Sequence[float],
             quat: Sequence[float], cov6: FloatArray, types: msgs.MsgTypes,
             twist_linear: Sequence[float] = (0.0, 0.0, 0.0),
             twist_angular: Sequence[float] = (0.0, 0.0, 0.0),
             twist_cov6: Any = None) -> Any | None:
    """nav_msgs/Odometry, or None (withheld) if any number is not finite."""
    vals = [*xyz, *quat, *np.asarray(cov6).reshape(-1)]
    if not all(math.isfinite(float(v)) for v in vals):
        return None
    return msgs.odometry(stamp_ns, frame, child, xyz, quat, cov6, twist_linear,
                         twist_angular, twist_cov6, types=types)


def transform(stamp_ns: int, frame: str, child: str, t_xy: Sequence[float], z: float,
              yaw: float, types: msgs.MsgTypes) -> Any | None:
    """geometry_msgs/TransformStamped of a yaw-only transform, or None if not finite."""
    if not all(math.isfinite(float(v)) for v in (*t_xy, z, yaw)):
        return None
    return msgs.transform_stamped(stamp_ns, frame, child, (t_xy[0], t_xy[1], z),
                                  yaw_quat(yaw), types)


def step_vector(stamp_ns: int, dx: float, dy: float, types: msgs.MsgTypes,
                frame: str = "pdr_odom") -> Any | None:
    """geometry_msgs/Vector3Stamped of one step's horizontal displacement."""
    if not (math.isfinite(dx) and math.isfinite(dy)):
        return None
    return msgs.vector3_stamped(stamp_ns, frame, (dx, dy, 0.0), types)


def diagnostic_array(stamp_ns: int, statuses: Sequence[tuple[int, str, str, Mapping[str, Any]]],
                     types: msgs.MsgTypes, hardware_id: str = "pdr_fusion") -> Any:
    """diagnostic_msgs/DiagnosticArray from (level, name, message, values) tuples."""
    kv_t = types("diagnostic_msgs/msg/KeyValue")
    st_t = types("diagnostic_msgs/msg/DiagnosticStatus")
    out = []
    for level, name, message, values in statuses:
        lvl: Any = int(level) if types.numpy_bytes else bytes([int(level)])
        kvs = [kv_t(key=str(k), value=_fmt(v)) for k, v in values.items()]
        out.append(st_t(level=lvl, name=name, message=message, hardware_id=hardware_id,
                        values=kvs))
    return types("diagnostic_msgs/msg/DiagnosticArray")(
        header=msgs.header(stamp_ns, "", types), status=out
    )


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else "nan"
    return str(v)


def diagnostic_level(status: Any) -> int:
    """The level of a DiagnosticStatus of either flavour as an int."""
    lv = status.level
    if isinstance(lv, (bytes, bytearray)):
        return int(lv[0])
    return int(lv)
