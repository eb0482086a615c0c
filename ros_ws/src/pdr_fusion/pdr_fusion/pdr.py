"""Pedestrian dead reckoning: gravity, steps, step length and heading in one engine.

`PdrEngine` takes IMU and magnetometer samples in time order and produces `Step`s in
`pdr_odom` (contract section 3: gravity-aligned, x magnetic east, y magnetic north, origin
where dead reckoning started). Each step's displacement is

    d_k = L_k [cos(psi_k), sin(psi_k)],  L_k = SL(f_k) (steps.StepLengthModel)        (1)

where psi_k is the circular mean of the walking-axis heading over the step's interval
(the yaw sway of a stride cancels in it). The dead-reckoned position p_k = p_{k-1} + d_k.

Its covariance (for `/pdr/odom`) is honest about what PDR does not know:

    P_k = P_w + var(psi) r_perp r_perp' + s_L^2 r r' + floor                          (2)

with r = p_k - p_0, r_perp = [-r_y, r_x]: a common heading error rotates the whole path
about the start, a step-length scale error stretches it (s_L = `length_scale_sigma`,
the model's error for an unknown walker), and P_w accumulates the per-step white errors
(`step_length_sigma_m` along, `step_heading_sigma_rad` across each step)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from indoorloc_core.geometry import quat_from_rotmat, wrap_angle

from .gravity import GravityConfig, GravityEstimator
from .heading import HeadingConfig, HeadingFilter, MagResult
from .steps import StepConfig, StepDetector, StepLengthModel

Vec3 = tuple[float, float, float]
FloatArray = NDArray[np.float64]
SIGNALS = ("auto", "vertical", "magnitude")


@dataclass(frozen=True)
class PdrConfig:
    """Everything the dead reckoning needs (each field is a node parameter)."""

    walk_axis: str = "x"
    step_signal: str = "auto"
    gravity: GravityConfig = field(default_factory=GravityConfig)
    steps: StepConfig = field(default_factory=StepConfig)
    length: StepLengthModel = field(default_factory=StepLengthModel)
    heading: HeadingConfig = field(default_factory=HeadingConfig)
    step_length_sigma_m: float = 0.05
    step_heading_sigma_rad: float = math.radians(3.0)
    length_scale_sigma: float = 0.1


@dataclass(frozen=True)
class Step:
    """One step in pdr_odom: stamp (ns), interval start (ns), length (m), walking heading
    psi (rad, CCW from magnetic east) and its variance, device yaw at the step, frequency,
    the displacement and the dead-reckoned position after it."""

    t_ns: int
    t_prev_ns: int
    length_m: float
    heading_rad: float
    heading_var_rad2: float
    frequency_hz: float
    dx_m: float
    dy_m: float
    x_m: float
    y_m: float
    index: int


class PdrEngine:
    """IMU + magnetometer in, steps and a pdr_odom pose out (module docstring)."""

    def __init__(self, config: PdrConfig | None = None) -> None:
        self.config = config or PdrConfig()
        c = self.config
        if c.step_signal not in SIGNALS:
            raise ValueError(f"step_signal must be one of {', '.join(SIGNALS)}")
        self.gravity = GravityEstimator(c.gravity)
        self.detector = StepDetector(c.steps)
        self.heading = HeadingFilter(c.heading, c.walk_axis)
        self.x_m = 0.0
        self.y_m = 0.0
        self.p_white = np.zeros((2, 2))
        self.distance_m = 0.0
        self.steps = 0
        self.has_mag = False
        self._t_imu: int | None = None
        self._t0_ns: int | None = None
        self._hist: deque[tuple[float, float]] = deque()  # (t_s, psi) for step headings
        self.last_gyro: Vec3 | None = None
        self.last_mag: MagResult | None = None

    # ------------------------------------------------------------------ inputs
    def imu(self, t_ns: int, accel: Vec3, gyro: Vec3 | None) -> list[Step]:
        """One IMU sample (specific force m/s^2, angular rate rad/s or None)."""
        if self._t0_ns is None:
            self._t0_ns = t_ns
        dt = 0.0 if self._t_imu is None else max(0.0, (t_ns - self._t_imu) * 1e-9)
        if dt > 1.0:  # a gap: do not integrate across it
            dt = 0.0
        self._t_imu = t_ns
        t_s = (t_ns - self._t0_ns) * 1e-9
        self.gravity.update(dt, accel, gyro)
        self.last_gyro = gyro
        h = self.heading
        h.propagate(t_s, dt, gyro, self.gravity.up_b)
        if not h.initialized and not self.has_mag and t_s > h.config.mag_reference_s + 1.0:
            h.start_unreferenced(t_s)  # no magnetometer after a while: relative heading
        if h.initialized:
            self._hist.append((t_s, h.psi))
            while self._hist and t_s - self._hist[0][0] > 8.0:
                self._hist.popleft()
        use_vertical = self.config.step_signal == "vertical" or (
            self.config.step_signal == "auto" and gyro is not None
        )
        sig = (
            self.gravity.vertical_accel(accel) if use_vertical
            else self.gravity.magnitude_accel(accel)
        )
        events = self.detector.update(t_s, sig)
        return [self._step(ev.t_s, ev.t_prev_s, ev.frequency_hz) for ev in events
                if self.heading.initialized]

    def mag(self, t_ns: int, field_t: Vec3) -> MagResult | None:
        """One magnetometer sample (tesla, body frame). Feed the IMU and the magnetometer
        in stamp order (the component does: `/imu/mag` waits for `/imu/data`): the
        hard-iron pairs integrate the gyro between two magnetometer samples."""
        if self._t0_ns is None or not self.gravity.initialized:
            return None
        self.has_mag = True
        t_s = (t_ns - self._t0_ns) * 1e-9
        self.last_mag = self.heading.mag_update(t_s, field_t, self.gravity.up_b)
        return self.last_mag

    # ------------------------------------------------------------------ steps
    def heading_between(self, t0_s: float, t1_s: float) -> float:
        """Circular mean of the heading history over [t0, t1] (the latest if empty)."""
        sx = sy = 0.0
        for t, psi in self._hist:
            if t0_s <= t <= t1_s:
                sx += math.cos(psi)
                sy += math.sin(psi)
        if sx == 0.0 and sy == 0.0:
            return self.heading.psi
        return math.atan2(sy, sx)

    def _step(self, t_s: float, t_prev_s: float, freq_hz: float) -> Step:
        c = self.config
        length = c.length.length_m(freq_hz)
        psi = self.heading_between(t_prev_s, t_s)
        dx, dy = length * math.cos(psi), length * math.sin(psi)
        self.x_m += dx
        self.y_m += dy
        self.distance_m += length
        self.steps += 1
        # P_w += R(psi) diag(s_L^2, (L s_psi)^2) R(psi)'   (per-step white errors)
        cs, sn = math.cos(psi), math.sin(psi)
        rot = np.array([[cs, -sn], [sn, cs]])
        self.p_white += rot @ np.diag([c.step_length_sigma_m**2,
                                       (length * c.step_heading_sigma_rad) ** 2]) @ rot.T
        assert self._t0_ns is not None
        return Step(
            t_ns=self._t0_ns + int(round(t_s * 1e9)),
            t_prev_ns=self._t0_ns + int(round(t_prev_s * 1e9)),
            length_m=length, heading_rad=psi, heading_var_rad2=self.heading.variance,
            frequency_hz=freq_hz, dx_m=dx, dy_m=dy, x_m=self.x_m, y_m=self.y_m,
            index=self.steps,
        )

    # ------------------------------------------------------------------ pose
    def position_cov(self) -> FloatArray:
        """2x2 covariance of the dead-reckoned position, equation (2)."""
        c = self.config
        r = np.array([self.x_m, self.y_m])
        r_perp = np.array([-self.y_m, self.x_m])
        var_psi = min(self.heading.variance, math.pi**2)
        return (self.p_white + var_psi * np.outer(r_perp, r_perp)
                + c.length_scale_sigma**2 * np.outer(r, r) + np.eye(2) * 1e-4)

    def rotation(self) -> FloatArray:
        """R_pdr_odom_base: body to pdr_odom, from up_b and the walking-axis heading."""
        up = np.asarray(self.gravity.up_b)
        a = np.asarray(self.heading.axis_b)
        ah = a - float(a @ up) * up
        n = float(np.linalg.norm(ah))
        if n < 1e-6:  # walking axis vertical: any horizontal axis will do
            ah = np.cross(up, [1.0, 0.0, 0.0])
            if np.linalg.norm(ah) < 1e-6:
                ah = np.cross(up, [0.0, 1.0, 0.0])
            n = float(np.linalg.norm(ah))
        e1 = ah / n
        e2 = np.cross(up, e1)
        m = np.stack([e1, e2, up])  # rows: level-frame axes in body coordinates
        psi = self.heading.psi
        cz, sz = math.cos(psi), math.sin(psi)
        rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
        return np.asarray(rz @ m)

    def quaternion(self) -> tuple[float, float, float, float]:
        """Orientation of base_link in pdr_odom (x, y, z, w)."""
        return quat_from_rotmat(self.rotation())

    def device_yaw(self) -> float:
        """ZYX yaw of base_link in pdr_odom (rad)."""
        r = self.rotation()
        return float(wrap_angle(math.atan2(r[1, 0], r[0, 0])))
