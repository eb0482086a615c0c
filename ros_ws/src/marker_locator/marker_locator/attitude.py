"""The device's attitude as far as the marker locator needs it: the camera mounting, the
gravity direction from `/imu/data` (estimated here, never assumed level: contract section 1),
and an optional heading from the IMU's own orientation.

Frames: `map` (x east, y north, z up), `base_link` (the phone body) and the optical frame
`camera` (z forward, x right, y down). `r_base_cam` rotates camera vectors into base_link,
`t_base_cam` is the camera centre in base_link."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from indoorloc_core.geometry import R_BASE_CAMERA_DEFAULT, rotmat_from_quat, rotmat_from_rpy

FloatArray = NDArray[np.float64]
GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True)
class Mounting:
    """Where the camera sits on base_link."""

    r_base_cam: FloatArray
    t_base_cam: FloatArray

    @classmethod
    def from_params(
        cls, x_m: float = 0.0, y_m: float = 0.0, z_m: float = 0.0, roll_deg: float = 0.0,
        pitch_deg: float = 0.0, yaw_deg: float = 0.0,
    ) -> Mounting:
        """The contract's mounting (optical axis along base_link +x: x_b = z_c, y_b = -x_c,
        z_b = -y_c) turned by roll/pitch/yaw about base_link's axes (R = Rz Ry Rx) and moved
        to (x, y, z) in base_link. All zero: the contract default."""
        r = rotmat_from_rpy(math.radians(roll_deg), math.radians(pitch_deg),
                            math.radians(yaw_deg)) @ R_BASE_CAMERA_DEFAULT
        return cls(r, np.array([x_m, y_m, z_m], dtype=np.float64))


class GravityFilter:
    """The up direction in base_link from the accelerometer, low-passed.

    With a gyro it is a complementary filter: the estimate is carried through rotations by
    the angular rate (a fixed world vector seen from a body turning at w obeys
    dg_b/dt = g_b x w_b) and pulled towards the measured specific force f_b/|f_b| with time
    constant `tau_s` (g <- g + (dt/tau) (f/|f| - g)); without a gyro it is that low-pass
    alone. Specific force more than `accel_gate` x g away from g in magnitude (a jolt) is
    not blended. After a gap longer than `max_gap_s` (or at the start) the filter restarts
    as a running mean of the first samples (gain 1/n until dt/tau is larger), so it
    converges in a few samples instead of `tau_s`; it is `ready` after `min_samples`."""

    def __init__(self, tau_s: float = 1.0, max_gap_s: float = 0.5, accel_gate: float = 0.5,
                 min_samples: int = 5) -> None:
        self.tau_s = float(tau_s)
        self.max_gap_s = float(max_gap_s)
        self.accel_gate = float(accel_gate)
        self.min_samples = int(min_samples)
        self._g: tuple[float, float, float] | None = None  # the up direction
        self.stamp_ns: int | None = None
        self._n = 0

    @property
    def ready(self) -> bool:
        return self._g is not None and self._n >= self.min_samples

    def update(self, stamp_ns: int, accel: FloatArray, gyro: FloatArray | None) -> None:
        """One IMU sample: specific force (m/s^2, base_link) and angular rate (rad/s) or
        None when the IMU has no gyro. Non-finite samples are ignored. Runs at the IMU
        rate, so on three floats rather than 3-element arrays (numpy's per-call overhead
        was most of its cost): the same operations in the same order."""
        fx, fy, fz = (float(v) for v in accel)
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if not math.isfinite(norm):
            return
        if self.stamp_ns is not None and stamp_ns <= self.stamp_ns:
            return  # out of order or repeated
        dt = 0.0 if self.stamp_ns is None else (stamp_ns - self.stamp_ns) * 1e-9
        if self._g is None or dt > self.max_gap_s:
            self._g, self._n = None, 0
        g = self._g
        if g is not None and gyro is not None:
            wx, wy, wz = (float(v) for v in gyro)
            if math.isfinite(wx) and math.isfinite(wy) and math.isfinite(wz):
                gx, gy, gz = g  # dg/dt = g x w
                gx, gy, gz = (gx + (gy * wz - gz * wy) * dt, gy + (gz * wx - gx * wz) * dt,
                              gz + (gx * wy - gy * wx) * dt)
                n = math.sqrt(gx * gx + gy * gy + gz * gz)
                g = (gx / n, gy / n, gz / n)
        self.stamp_ns = int(stamp_ns)
        if not abs(norm - GRAVITY_MPS2) <= self.accel_gate * GRAVITY_MPS2:
            self._g = g
            return
        mx, my, mz = fx / norm, fy / norm, fz / norm
        self._n += 1
        if g is None:
            self._g = (mx, my, mz)
            return
        alpha = min(max(dt / self.tau_s, 1.0 / self._n) if self.tau_s > 0 else 1.0, 1.0)
        gx, gy, gz = g[0] + alpha * (mx - g[0]), g[1] + alpha * (my - g[1]), \
            g[2] + alpha * (mz - g[2])  # g <- g + a (f/|f| - g)
        n = math.sqrt(gx * gx + gy * gy + gz * gz)
        self._g = (gx / n, gy / n, gz / n)

    @property
    def up_base(self) -> FloatArray | None:
        """The current up direction in base_link (unit), None before the first sample."""
        return None if self._g is None else np.array(self._g)

    def up_at(self, stamp_ns: int) -> FloatArray | None:
        """The up direction for a measurement at `stamp_ns`, or None when the filter is not
        ready or its last sample is more than `max_gap_s` away from it."""
        if not self.ready or self.stamp_ns is None:
            return None
        if abs(stamp_ns - self.stamp_ns) * 1e-9 > self.max_gap_s:
            return None
        return self.up_base


@dataclass(frozen=True)
class ImuSample:
    """What one `sensor_msgs/Imu` message holds (None where the message says "none")."""

    stamp_ns: int
    accel: FloatArray
    gyro: FloatArray | None
    orientation: tuple[float, float, float, float] | None  # (x, y, z, w), base_link in world
    yaw_var_rad2: float | None  # orientation_covariance[8] when given and positive


def imu_sample(msg: Any, stamp_ns: int) -> ImuSample:
    """Adapter: `sensor_msgs/Imu` -> ImuSample. `angular_velocity_covariance[0] = -1` means
    no gyro, `orientation_covariance[0] = -1` no orientation (the message definition)."""
    a = msg.linear_acceleration
    accel = np.array([a.x, a.y, a.z], dtype=np.float64)
    gyro = None
    if float(msg.angular_velocity_covariance[0]) != -1.0:
        w = msg.angular_velocity
        gyro = np.array([w.x, w.y, w.z], dtype=np.float64)
    orientation = None
    yaw_var = None
    if float(msg.orientation_covariance[0]) != -1.0:
        q = msg.orientation
        quat = (float(q.x), float(q.y), float(q.z), float(q.w))
        n = math.sqrt(sum(v * v for v in quat))
        if math.isfinite(n) and n > 0.5:
            orientation = quat
            var = float(msg.orientation_covariance[8])
            yaw_var = var if math.isfinite(var) and var > 0.0 else None
    return ImuSample(stamp_ns, accel, gyro, orientation, yaw_var)


def camera_yaw_from_orientation(quat: tuple[float, float, float, float],
                                r_base_cam: FloatArray) -> float | None:
    """Yaw (in the orientation's world frame) of the camera's horizontal forward direction:
    the optical axis R_wb R_bc e_z projected on the horizontal plane. None when the camera
    looks (almost) straight up or down."""
    axis = rotmat_from_quat(quat) @ r_base_cam[:, 2]
    if math.hypot(axis[0], axis[1]) < 0.2:
        return None
    return math.atan2(float(axis[1]), float(axis[0]))


class HeadingTracker:
    """A small heading filter between tag sightings: the device rotation from the last
    confident tag heading, carried forward by the gyro.

    Predict (every IMU sample with a gyro): R_map_base <- R_map_base Exp(w dt) and
    sigma <- sigma + drift dt (a gyro bias makes the yaw error grow linearly).
    Update (a tag heading yaw_m with sigma_m and its rotation R_m): inverse-variance
    weighting, w = sigma^2 / (sigma^2 + sigma_m^2), yaw <- yaw + w (yaw_m - yaw),
    sigma^2 <- (1 - w) sigma^2; the tilt is the measurement's. A measurement more than
    `gate` sigmas away restarts the track from it. The track ends after a gyro gap longer
    than `max_gap_s`, or `max_age_s` after its last update."""

    def __init__(self, drift_rad_per_s: float, max_age_s: float, max_gap_s: float,
                 gate: float = 4.0) -> None:
        self.drift = float(drift_rad_per_s)
        self.max_age_s = float(max_age_s)
        self.max_gap_s = float(max_gap_s)
        self.gate = float(gate)
        self.r_map_base: FloatArray | None = None
        self.sigma_rad = 0.0
        self.stamp_ns = 0  # last gyro sample
        self.updated_ns = 0  # last measurement

    def reset(self) -> None:
        self.r_map_base = None

    def on_gyro(self, stamp_ns: int, gyro: FloatArray | None) -> None:
        if self.r_map_base is None:
            return
        if gyro is None or not np.all(np.isfinite(gyro)) or \
                (stamp_ns - self.stamp_ns) * 1e-9 > self.max_gap_s:
            self.r_map_base = None
            return
        dt = (stamp_ns - self.stamp_ns) * 1e-9
        if dt <= 0.0:
            return
        wx, wy, wz = (float(v) * dt for v in gyro)
        th = math.sqrt(wx * wx + wy * wy + wz * wz)
        if th > 1e-12:  # Exp(w dt) = I + sin(th) K + (1 - cos(th)) K^2, K = [w / th]x
            x, y, z = wx / th, wy / th, wz / th
            s, c1 = math.sin(th), 1.0 - math.cos(th)  # K^2 = k k' - I
            self.r_map_base = self.r_map_base @ np.array([
                [1.0 - c1 * (y * y + z * z), c1 * x * y - s * z, c1 * x * z + s * y],
                [c1 * x * y + s * z, 1.0 - c1 * (x * x + z * z), c1 * y * z - s * x],
                [c1 * x * z - s * y, c1 * y * z + s * x, 1.0 - c1 * (x * x + y * y)]])
        self.sigma_rad += self.drift * dt
        self.stamp_ns = stamp_ns

    def prior(self, stamp_ns: int, r_base_cam: FloatArray) -> tuple[float, float, FloatArray
                                                                     ] | None:
        """(yaw of the optical axis, sigma, R_map_base) now, or None without a track."""
        if self.r_map_base is None:
            return None
        if abs(stamp_ns - self.stamp_ns) * 1e-9 > self.max_gap_s or \
                (stamp_ns - self.updated_ns) * 1e-9 > self.max_age_s:
            return None
        axis = self.r_map_base @ r_base_cam[:, 2]
        if math.hypot(axis[0], axis[1]) < 0.2:
            return None
        return math.atan2(float(axis[1]), float(axis[0])), self.sigma_rad, self.r_map_base

    def update(self, stamp_ns: int, gyro_stamp_ns: int, r_map_base: FloatArray,
               yaw_cam_rad: float, sigma_rad: float, r_base_cam: FloatArray) -> None:
        """Fuse a tag heading (the camera's yaw `yaw_cam_rad` of rotation `r_map_base`)."""
        p = self.prior(stamp_ns, r_base_cam)
        if p is None:
            self.r_map_base, self.sigma_rad = np.array(r_map_base), float(sigma_rad)
        else:
            yaw, sig, _ = p
            d = math.atan2(math.sin(yaw_cam_rad - yaw), math.cos(yaw_cam_rad - yaw))
            if abs(d) > self.gate * math.hypot(sig, sigma_rad):
                self.r_map_base, self.sigma_rad = np.array(r_map_base), float(sigma_rad)
            else:
                w = sig * sig / (sig * sig + sigma_rad * sigma_rad)
                # yaw_new = yaw_m - (1 - w) d: the measurement turned back towards the track
                a = -(1.0 - w) * d
                c, s = math.cos(a), math.sin(a)
                rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                self.r_map_base = rz @ np.asarray(r_map_base)
                self.sigma_rad = math.sqrt((1.0 - w) * sig * sig)
        self.stamp_ns = max(self.stamp_ns, gyro_stamp_ns)
        self.updated_ns = stamp_ns
