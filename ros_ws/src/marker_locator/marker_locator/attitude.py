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


@dataclass(frozen=True)
class VioSample:
    """What one `/vio/odom` message gives the tracker: base_link's orientation in `odom`."""

    stamp_ns: int
    quat: tuple[float, float, float, float]  # (x, y, z, w)


def vio_sample(msg: Any, stamp_ns: int) -> VioSample | None:
    """Adapter: `nav_msgs/Odometry` (`/vio/odom`) -> VioSample, or None when its orientation
    is not a finite quaternion of unit-ish norm (a bad message: the caller counts it)."""
    q = msg.pose.pose.orientation
    quat = (float(q.x), float(q.y), float(q.z), float(q.w))
    n = math.sqrt(sum(v * v for v in quat))
    if not (math.isfinite(n) and 0.5 < n < 2.0):
        return None
    return VioSample(int(stamp_ns), (quat[0] / n, quat[1] / n, quat[2] / n, quat[3] / n))


@dataclass(frozen=True)
class TrackerConfig:
    """The heading tracker's noise model and limits (the node's `track_*` parameters)."""

    gyro_noise_rad_per_sqrt_s: float = math.radians(0.01)  # angle random walk
    bias_sigma_rad_per_s: float = math.radians(1.0)  # prior of each gyro-bias axis
    bias_rw_rad_per_s_sqrt_s: float = math.radians(0.002)  # bias random walk
    scale_sigma: float = 0.01  # prior of the gyro's scale-factor error
    vio_yaw_noise_rad_per_sqrt_s: float = math.radians(0.5)  # VIO's yaw random walk
    vio_timeout_s: float = 0.2  # VIO older than this: the gyro carries the heading
    tag_bias_tau_s: float = 10.0  # correlation time of the tags' shared heading error
    max_age_s: float = 60.0  # a track not updated for this long ends
    max_gap_s: float = 0.5  # a gyro gap longer than this ends the track
    gate: float = 4.0  # an innovation beyond gate x sigma restarts the track


def _exp_so3(wx: float, wy: float, wz: float) -> FloatArray:
    """Exp([w]x) = I + sin(th) K + (1 - cos(th)) K^2, K = [w / th]x, K^2 = k k' - I."""
    th = math.sqrt(wx * wx + wy * wy + wz * wz)
    if th <= 1e-12:
        return np.eye(3)
    x, y, z = wx / th, wy / th, wz / th
    s, c1 = math.sin(th), 1.0 - math.cos(th)
    return np.array([
        [1.0 - c1 * (y * y + z * z), c1 * x * y - s * z, c1 * x * z + s * y],
        [c1 * x * y + s * z, 1.0 - c1 * (x * x + z * z), c1 * y * z - s * x],
        [c1 * x * z - s * y, c1 * y * z + s * x, 1.0 - c1 * (x * x + y * y)]])


def _rot_z(a: float) -> FloatArray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class HeadingTracker:
    """The device's heading between tag sightings: a small error-state Kalman filter.

    Nominal state: R = R_map_base (the last confident tag headings carried forward), the
    gyro bias b (rad/s, body axes), the gyro scale-factor error s and c, the heading error
    shared by successive views of the same tags (the resection's systematic part: corner
    bias, the camera model; a first-order Gauss-Markov process of the sigma each measurement
    gives for it, correlation time `tag_bias_tau_s`, independent for another set of tags).
    Error state x = [dyaw, db_x, db_y, db_z, ds, dc] (dyaw about map +z), covariance P
    (6x6). Without c, ten frames of one tag would count as ten independent headings: the
    filter would claim a tenth of their error and learn a bias from the drift of that error
    as the view changes.

    Gyro model: w_meas = (1 + s) w_true + b + n, n white (`gyro_noise`, rad/sqrt(s)).
    Predict with the gyro (a sample w over dt, `u` the up direction in base_link from the
    gravity filter):
        w_c = (w - b) / (1 + s)                 the corrected rate
        R <- R Exp(w_c dt), levelled when read  (gravity observes roll and pitch: R is
                                                 turned about a horizontal axis so that
                                                 R u = +z; its yaw is untouched)
        dyaw' = dyaw - dt u.db - dt (u.w_c) ds  (only the rate about the vertical moves
                                                 the heading)
        F = I, F[0, 1:4] = -dt u^T, F[0, 4] = -dt u.w_c
        Q = diag(q_g dt, q_b dt, q_b dt, q_b dt, 0)
        P <- F P F^T + Q
    Predict with VIO (`/vio/odom` fresh, i.e. its last message less than `vio_timeout_s`
    old): R is carried by VIO's rotation between its frames, dR = R_odom_base(t0)^T
    R_odom_base(t1), which replaces the gyro's rotation G integrated over the same
    interval (R <- R G^T dR: the corrections applied in between are left-multiplied in the
    map frame, so they commute with it); between VIO messages the gyro bridges, and P grows
    by the VIO yaw noise instead (F = I, Q[0, 0] = q_vio dt: the gyro bias does not move a
    VIO-carried heading).
    Update with a tag heading z (optical-axis yaw, white variance r, shared-error sigma
    sig_c) of tags `key`: first c is carried from the last update, c <- phi c,
    P_c. <- phi P_c., P_cc += sig_c^2 (1 - phi^2), phi = exp(-dt / tau) (phi = 0 for other
    tags: c restarts from its prior); then
    h = the optical-axis yaw of R plus c, H = [1, 0, 0, 0, 0, 1] (a left rotation Rz(d)
    turns the optical axis's yaw by d),
        v = wrap(z - h),  S = H P H^T + r,  K = P H^T / S
        x = K v:  R <- Rz(x_0) R,  b <- b + x_1:4,  s <- s + x_4,  c <- c + x_5
        P <- (I - K H) P (I - K H)^T + K r K^T        (Joseph form)
    so every confident tag heading also teaches the bias (through the cross-covariance the
    predictions built between dyaw and db). A measurement more than `gate` sigmas of S away
    restarts the heading from it (P's heading row and column reset, r on the diagonal) but
    keeps the bias it has learnt: a sensor's bias outlives one track. The track ends after a
    gyro gap longer than `max_gap_s` (without VIO) or `max_age_s` after its last update; the
    bias estimate stays, its variance growing by the random walk."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config if config is not None else TrackerConfig()
        c = self.config
        self.r_map_base: FloatArray | None = None
        self.bias = np.zeros(3)  # rad/s, body axes
        self.scale = 0.0
        self.p = np.diag([0.0, *[c.bias_sigma_rad_per_s ** 2] * 3, c.scale_sigma ** 2, 0.0])
        self.tag_bias = 0.0
        self.key: tuple[int, ...] = ()  # the tags of the last update
        self.stamp_ns = 0  # the time R and P refer to (last propagation)
        self.updated_ns = 0  # last measurement
        self.dropped = 0  # non-finite gyro / VIO samples ignored
        self._gyro: tuple[float, float, float] | None = None  # last finite rate sample
        self._vio: VioSample | None = None  # the VIO anchor: R was carried to its stamp
        self._g = np.eye(3)  # gyro rotation integrated since the VIO anchor
        self._timed = False  # stamp_ns set by a sample
        self._up: FloatArray | None = None  # the latest up direction in base_link

    @property
    def sigma_rad(self) -> float:
        return math.sqrt(max(float(self.p[0, 0]), 0.0))

    def reset(self) -> None:
        self.r_map_base = None

    def _vio_live(self, stamp_ns: int) -> bool:
        return self._vio is not None and \
            (stamp_ns - self._vio.stamp_ns) * 1e-9 <= self.config.vio_timeout_s

    def _rotate(self, w: tuple[float, float, float], dt: float, up: FloatArray | None) -> None:
        """R <- R Exp(w_c dt), G <- G Exp(w_c dt), P predicted (class doc). Runs at the IMU
        rate, so F P F^T is done as the rank update it is (F = I + e_0 f^T):
        P' = P + e_0 a^T + a e_0^T + (f.a) e_0 e_0^T with a = P f; and R is levelled when
        it is read (`_levelled`), not at every sample."""
        c = self.config
        if up is not None:
            self._up = up
        k = 1.0 / (1.0 + self.scale)
        b = self.bias
        wx, wy, wz = (w[0] - b[0]) * k, (w[1] - b[1]) * k, (w[2] - b[2]) * k
        if dt <= 0.0:
            return
        step = _exp_so3(wx * dt, wy * dt, wz * dt)
        if self._vio is not None:
            self._g = self._g @ step
        rw = c.bias_rw_rad_per_s_sqrt_s ** 2 * dt
        p = self.p
        if self.r_map_base is not None:
            self.r_map_base = self.r_map_base @ step
            if self._vio_live(self.stamp_ns):
                p[0, 0] += c.vio_yaw_noise_rad_per_sqrt_s ** 2 * dt  # VIO will carry it
            else:
                u = self._up if self._up is not None else self.r_map_base.T[:, 2]
                ux, uy, uz = float(u[0]), float(u[1]), float(u[2])
                # f = [0, -dt u, -dt u.w_c, 0]: dyaw' = dyaw - dt u.db - dt (u.w_c) ds
                f = np.array([0.0, -dt * ux, -dt * uy, -dt * uz,
                              -dt * (ux * wx + uy * wy + uz * wz), 0.0])
                a = p @ f
                fa = float(f @ a)
                p[0, :] += a
                p[:, 0] += a
                p[0, 0] += fa + c.gyro_noise_rad_per_sqrt_s ** 2 * dt
        p[1, 1] += rw
        p[2, 2] += rw
        p[3, 3] += rw

    def _levelled(self) -> None:
        """Level R with the latest up direction (gravity observes roll and pitch)."""
        if self.r_map_base is not None and self._up is not None:
            self.r_map_base = _level(self.r_map_base, self._up)

    def on_gyro(self, stamp_ns: int, gyro: FloatArray | None,
                up_base: FloatArray | None = None) -> None:
        """One IMU sample (rate in rad/s, base_link) and the up direction in base_link
        (None: not levelled). Non-finite rates are ignored and counted."""
        if gyro is None:
            return
        w = (float(gyro[0]), float(gyro[1]), float(gyro[2]))
        if not all(math.isfinite(v) for v in w):
            self.dropped += 1
            return
        if self._timed and stamp_ns <= self.stamp_ns:
            return  # out of order, repeated, or already covered by VIO
        dt = (stamp_ns - self.stamp_ns) * 1e-9
        gap = not self._timed or dt > self.config.max_gap_s
        if gap:
            if self.r_map_base is not None and not self._vio_live(stamp_ns):
                self.r_map_base = None  # a gyro gap without VIO ends the track
            self._rotate(w, 0.0, up_base)
            # the bias still random-walks while nothing is carried
            self.p[1:4, 1:4] += np.eye(3) * self.config.bias_rw_rad_per_s_sqrt_s ** 2 * (
                dt if self._timed else 0.0)
        else:
            self._rotate(w, dt, up_base)
        self._gyro = w
        self.stamp_ns = int(stamp_ns)
        self._timed = True

    def on_vio(self, s: VioSample) -> None:
        """One `/vio/odom` orientation: carry R by VIO's rotation since the anchor."""
        if not all(math.isfinite(v) for v in s.quat):
            self.dropped += 1
            return
        prev = self._vio
        if prev is not None and s.stamp_ns <= prev.stamp_ns:
            return  # out of order
        if self._timed and s.stamp_ns < self.stamp_ns:  # the gyro is past it: re-anchor later
            self._vio = None
            return
        if self._gyro is not None and s.stamp_ns > self.stamp_ns and \
                (s.stamp_ns - self.stamp_ns) * 1e-9 <= self.config.max_gap_s:
            # the last rate held up to the VIO stamp, so G covers exactly [t0, t1]
            self._rotate(self._gyro, (s.stamp_ns - self.stamp_ns) * 1e-9, None)
            self.stamp_ns = s.stamp_ns
        bridged = prev is not None and \
            (s.stamp_ns - prev.stamp_ns) * 1e-9 <= self.config.vio_timeout_s
        if bridged and self.r_map_base is not None and prev is not None:
            d_r = rotmat_from_quat(prev.quat).T @ rotmat_from_quat(s.quat)
            self.r_map_base = self.r_map_base @ self._g.T @ d_r  # R <- R G^T dR
        self._vio = s
        self._g = np.eye(3)
        self.stamp_ns = max(self.stamp_ns, s.stamp_ns) if self._timed else s.stamp_ns
        self._timed = True

    def prior(self, stamp_ns: int, r_base_cam: FloatArray) -> tuple[float, float, FloatArray
                                                                     ] | None:
        """(yaw of the optical axis, sigma, R_map_base) now, or None without a track."""
        if self.r_map_base is None:
            return None
        if abs(stamp_ns - self.stamp_ns) * 1e-9 > self.config.max_gap_s or \
                (stamp_ns - self.updated_ns) * 1e-9 > self.config.max_age_s:
            return None
        self._levelled()
        assert self.r_map_base is not None
        axis = self.r_map_base @ r_base_cam[:, 2]
        if math.hypot(axis[0], axis[1]) < 0.2:
            return None
        return math.atan2(float(axis[1]), float(axis[0])), self.sigma_rad, self.r_map_base

    def _carry_tag_bias(self, stamp_ns: int, key: tuple[int, ...], var_c: float) -> None:
        """c <- phi c with its covariance (class doc); phi = 0 for another set of tags."""
        c = self.config
        dt = max((stamp_ns - self.updated_ns) * 1e-9, 0.0)
        phi = math.exp(-dt / c.tag_bias_tau_s) if key == self.key and c.tag_bias_tau_s > 0 \
            else 0.0
        self.tag_bias *= phi
        self.p[5, :] *= phi
        self.p[:, 5] *= phi
        self.p[5, 5] += var_c * (1.0 - phi * phi)
        self.key = key

    def update(self, stamp_ns: int, r_map_base: FloatArray, yaw_cam_rad: float,
               sigma_rad: float, r_base_cam: FloatArray, key: tuple[int, ...] = (),
               shared_sigma_rad: float = 0.0) -> str:
        """Fuse a tag heading (the camera's yaw `yaw_cam_rad` of rotation `r_map_base`,
        white standard deviation `sigma_rad` and `shared_sigma_rad` of the error shared with
        other views of the tags `key`); returns "start", "restart", "update" or
        "rejected"."""
        r = float(sigma_rad) ** 2
        var_c = float(shared_sigma_rad) ** 2
        if not (math.isfinite(yaw_cam_rad) and math.isfinite(r) and r > 0.0
                and math.isfinite(var_c) and np.all(np.isfinite(r_map_base))):
            return "rejected"
        p = self.prior(stamp_ns, r_base_cam)
        self._carry_tag_bias(stamp_ns, tuple(key), var_c)
        self.updated_ns = int(stamp_ns)
        if p is not None:
            v = _wrap(yaw_cam_rad - p[0] - self.tag_bias)  # v = z - h
            s = float(self.p[0, 0] + 2.0 * self.p[0, 5] + self.p[5, 5]) + r  # H P H^T + R
            if abs(v) <= self.config.gate * math.sqrt(s):
                k = (self.p[:, 0] + self.p[:, 5]) / s  # K = P H^T S^-1
                x = k * v
                assert self.r_map_base is not None
                self.r_map_base = _rot_z(float(x[0])) @ self.r_map_base
                self.bias = self.bias + x[1:4]
                self.scale += float(x[4])
                self.tag_bias += float(x[5])
                a = np.eye(6)
                a[:, 0] -= k  # I - K H
                a[:, 5] -= k
                self.p = a @ self.p @ a.T + r * np.outer(k, k)  # Joseph form
                self.p = 0.5 * (self.p + self.p.T)
                return "update"
        kind = "start" if p is None else "restart"
        # the heading restarts from the measurement: yaw = z - c, c from its prior
        self.r_map_base = _rot_z(-self.tag_bias) @ np.array(r_map_base, dtype=np.float64)
        self.p[0, :] = 0.0
        self.p[:, 0] = 0.0
        self.p[0, 0] = r + float(self.p[5, 5])
        self.p[0, 5] = self.p[5, 0] = -float(self.p[5, 5])  # yaw = z - c
        self.stamp_ns = max(self.stamp_ns, int(stamp_ns)) if self._timed else int(stamp_ns)
        self._timed = True
        return kind


def _level(r_map_base: FloatArray, up_base: FloatArray) -> FloatArray:
    """R turned (right-multiplied by the smallest body rotation) so that R u = +z."""
    a = r_map_base.T[:, 2]  # where R puts +z, in body
    n = float(np.linalg.norm(up_base))
    if not (math.isfinite(n) and n > 0.5):
        return r_map_base
    u = up_base / n
    ax = np.cross(u, a)  # C u = a, C = Exp(angle * axis)
    sn = float(np.linalg.norm(ax))
    if sn < 1e-12:
        return r_map_base
    ang = math.atan2(sn, float(u @ a))
    ax = ax * (ang / sn)
    return np.asarray(r_map_base @ _exp_so3(float(ax[0]), float(ax[1]), float(ax[2])))
