"""Heading Kalman filter: gyro-integrated heading corrected by the tilt-compensated
magnetometer, with magnetic-disturbance detection.

Heading. `psi` is the azimuth, counter-clockwise from magnetic east (pdr_odom x), of the
horizontal projection of one body axis `a` (the walking axis, `walk_axis`). With the body
frame's up vector u (from `gravity.py`), the horizontal projection a_h = a - (a.u) u, and
the angular rate w, the exact rate of that azimuth is

    dpsi/dt = w.u - (a.u) (w.a - (w.u)(a.u)) / (1 - (a.u)^2)                       (1)

(the first term is the rate about the vertical; the second removes the part of a rotation
about the tilted axis itself that does not move its projection). It is integrated per IMU
sample with the bias estimate removed: psi <- psi + (dpsi/dt - b) dt.

Magnetometer heading (tilt compensated): with the field f = m - h in the body frame (m as
the phone reports it, h the estimated residual hard-iron offset, `magcal.py`), north_b =
normalise(f - (f.u) u) and east_b = north_b x u; psi_mag = atan2(a.north_b, a.east_b).

Error-state Kalman filter (filterpy `KalmanFilter`, dim_x = 5): dx = [d_psi, d_b, d_h],
the errors of the integrated heading, of the bias b (rad/s) of the rate about the
vertical, and of the hard-iron offset h (uT, 3 body axes). Between updates (interval T):

    F = I + [[0, -T, 0], [0, 0, 0], [0, 0, 0]]                                     (2)
    Q = blockdiag([[q_g T + q_b T^3 / 3, -q_b T^2 / 2], [-q_b T^2 / 2, q_b T]], q_h T I3)   (3)

with q_g = gyro_noise^2 (angle random walk, plus tilt and scale errors), q_b =
gyro_bias_rw^2 and q_h = hard_iron_rw^2. Measurements (filterpy's Joseph-form update; the
estimated errors are injected into psi, b, h and reset to zero):
  * magnetometer heading, at most every `mag_update_period_s`: z = wrap(psi_mag - psi) =
    d_psi + J d_h + v, H = [1, 0, J] with J = d psi_mag / d f = east_b' / |f_h|,
    R = mag_sigma^2 (times a down-weighting factor). Through J a heading-dependent error
    that the gyro does not confirm is put on h, and a later correction of h moves psi;
  * hard-iron pair, every `hard_iron_window_s` (magcal.py, equation (1)): z = m2 - Q m1 -
    (I - Q) h = (I - Q) d_h + v, H = [0, 0, I - Q], R = 2 hard_iron_pair_sigma^2 I,
    skipped if z' S^-1 z > `hard_iron_gate_chi2` (a field gradient: the phone walked
    past iron).

Disturbance detection, per magnetometer sample (score s = the largest of the ratios):
  * field magnitude |f| off its reference by more than `mag_norm_tolerance_ut`;
  * inclination (dip) asin(-f.u / |f|) off its reference by more than
    `mag_dip_tolerance_deg`;
  * disagreement with the gyro: over the last `mag_window_s`, the change of psi_mag minus
    the change of the bias-corrected gyro heading, more than `mag_gyro_tolerance_deg`
    (a field whose direction changes while the phone does not turn is not the Earth's);
  * s <= 1: full weight; 1 < s <= 2: R times s^4 (down-weighted); s > 2: skipped;
    after that, the innovation gate d^2 = z^2 / S <= `mag_gate_chi2` (else skipped).
References of magnitude and dip: the medians over the last `mag_reference_window_s` of
gyro-consistent samples (one every 0.2 s; ready after `mag_reference_s`), whatever their
score, so a reference learnt inside a disturbance is replaced once the walk leaves it
(a reference fed only by accepted samples would lock the Earth's field out); set
`mag_norm_ut` / `mag_dip_deg` to fix them to the site's values (e.g. from NOAA's World
Magnetic Model). When the learnt references move by more than twice the tolerances from
those the heading was started with, that heading came from a field now taken for a
disturbance: its variance is raised back to at least mag_sigma^2 + J P_h J' and its
correlations with b and h are dropped (`counts["restarts"]`), so the new field restarts it
rather than its error being taken for a bias or a hard-iron offset.
Start: psi is the circular mean of psi_mag - psi_gyro over the first `mag_reference_s`
of samples that agree with the gyro and the references, carried forward by the gyro, with
var = mag_sigma^2 + J P_h J' and cov(d_psi, d_h) = -J P_h (the start inherits the
hard-iron error); if no sample agrees within `mag_start_timeout_s`, the circular mean of
all of them, its circular variance added.

No gyro: psi follows the magnetometer alone (the KF with a heading random walk of
`no_gyro_heading_rw_rad_rt_s`; h is not observable and not estimated). No magnetometer:
psi starts at 0 (the walking axis' initial direction is pdr_odom +x, not magnetic east)
and its variance says the absolute heading is unknown; a magnetometer appearing later
references it through the same start procedure."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from indoorloc_core.geometry import wrap_angle

from .magcal import RotationPairs, field_heading_jacobian

Vec3 = tuple[float, float, float]

AXES: dict[str, Vec3] = {
    "x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
    "y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
    "z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
}
"""Body axes a walking axis can be (contract: base_link x is the camera's look direction;
a real Android phone held for texting walks along its y axis)."""


@dataclass(frozen=True)
class HeadingConfig:
    """Parameters of the heading filter (see the module docstring)."""

    gyro_noise_rad_rt_s: float = 0.002
    gyro_bias_rw_rad_s_rt_s: float = 1e-4
    gyro_bias_sigma0_rad_s: float = 0.01
    mag_sigma_rad: float = math.radians(10.0)
    mag_update_period_s: float = 0.1
    mag_norm_tolerance_ut: float = 3.0
    mag_dip_tolerance_deg: float = 3.0
    mag_gyro_tolerance_deg: float = 4.0
    mag_window_s: float = 1.0
    mag_gate_chi2: float = 10.83
    mag_norm_ut: float = 0.0
    mag_dip_deg: float = 0.0
    mag_reference_s: float = 2.0
    mag_reference_window_s: float = 60.0
    """Window of the running medians of |f| and dip (s): long enough that disturbances
    (metres of walking) are a minority in it, short enough to follow a new building."""
    mag_start_timeout_s: float = 10.0
    """Start from all samples if none agreed with gyro and references for this long (s)."""
    hard_iron_sigma0_ut: float = 5.0
    """Prior sigma per axis of the residual hard-iron offset after the operating system's
    own calibration (uT); 0 disables the estimate. Phone hard iron is tens of uT; the
    OS's estimate, learnt wherever the phone was, is often several uT off."""
    hard_iron_rw_ut_rt_s: float = 0.01
    """Random walk of the hard-iron offset (uT/sqrt(s)): 0.6 uT per hour (temperature)."""
    hard_iron_window_s: float = 1.0
    """Time between the two samples of a hard-iron pair (s): long enough to turn, short
    enough to stay within a metre or so of walking."""
    hard_iron_pair_sigma_ut: float = 2.0
    """Sigma per axis of one sample of a pair (uT): sensor noise (~0.5 uT) plus the change
    of a building's field over a metre (1-2 uT away from iron)."""
    hard_iron_gate_chi2: float = 11.34
    """Gate of a pair's innovation (chi-square, 3 dof, 99 %)."""
    no_gyro_heading_rw_rad_rt_s: float = 0.2


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def azimuth_rate(gyro: Vec3, up_b: Vec3, axis_b: Vec3) -> float:
    """Rate (rad/s) of the azimuth of the horizontal projection of `axis_b`, equation (1);
    the rate about the vertical alone where the axis is within ~18 deg of vertical."""
    wu = _dot(gyro, up_b)
    au = _dot(axis_b, up_b)
    h2 = 1.0 - au * au
    if h2 < 0.1:
        return wu
    return wu - au * (_dot(gyro, axis_b) - wu * au) / h2


def mag_heading(field: Vec3, up_b: Vec3, axis_b: Vec3) -> float | None:
    """Tilt-compensated magnetic azimuth (rad, CCW from magnetic east) of the horizontal
    projection of `axis_b`; None if the field is (nearly) vertical."""
    mu = _dot(field, up_b)
    nh = (field[0] - mu * up_b[0], field[1] - mu * up_b[1], field[2] - mu * up_b[2])
    n = math.sqrt(_dot(nh, nh))
    if n < 1e-9:
        return None
    north = (nh[0] / n, nh[1] / n, nh[2] / n)
    east = _cross(north, up_b)
    return math.atan2(_dot(axis_b, north), _dot(axis_b, east))


@dataclass(frozen=True)
class MagResult:
    """What became of one magnetometer sample."""

    status: str  # "init" | "accepted" | "downweighted" | "rejected" | "skipped"
    reason: str = ""
    score: float = 0.0


class HeadingFilter:
    """Gyro + magnetometer heading filter (module docstring)."""

    def __init__(self, config: HeadingConfig | None = None, axis: str = "x") -> None:
        self.config = config or HeadingConfig()
        if axis not in AXES:
            raise ValueError(f"walk axis must be one of {', '.join(AXES)}, got {axis!r}")
        self.axis_b = AXES[axis]
        c = self.config
        self.kf = KalmanFilter(dim_x=5, dim_z=1)
        self.kf.H = np.array([[1.0, 0.0, 0.0, 0.0, 0.0]])
        self.kf.P = np.diag([math.pi**2, c.gyro_bias_sigma0_rad_s**2]
                            + [c.hard_iron_sigma0_ut**2] * 3)
        self.psi = 0.0  # nominal heading (rad)
        self.bias = 0.0  # nominal bias of the rate about the vertical (rad/s)
        self.hard_iron = np.zeros(3)  # nominal residual hard-iron offset (uT, body)
        self.estimate_hard_iron = c.hard_iron_sigma0_ut > 0.0
        self._pairs = RotationPairs(c.hard_iron_window_s)
        self.initialized = False
        self.referenced = False  # psi is relative to magnetic east (a magnetometer seen)
        self.has_gyro = False
        self._t_pred: float | None = None  # time of the last covariance prediction
        self._psi_gyro = 0.0  # bias-corrected gyro heading, never corrected
        self._hist: deque[tuple[float, float, float]] = deque()  # (t, psi_mag, psi_gyro)
        self._ref_buf: deque[tuple[float, Vec3, Vec3]] = deque()  # (t, raw m (uT), up_b)
        self.ref_norm_ut = c.mag_norm_ut if c.mag_norm_ut > 0 else 0.0
        self.ref_dip_rad = math.radians(c.mag_dip_deg) if c.mag_norm_ut > 0 else 0.0
        self.ref_ready = c.mag_norm_ut > 0
        self._t_last_update: float | None = None
        self._init_t0: float | None = None
        self._init_sum = (0.0, 0.0)
        self._init_n = 0
        self._init_all = (0.0, 0.0, 0)
        # the references when the heading was (re)started from the magnetometer; a change
        # beyond twice the tolerances restarts the heading's covariance
        self._ref_at_start: list[tuple[float, Vec3, Vec3]] | None = None  # its samples
        self._ref_changed = False
        self.counts = {"accepted": 0, "downweighted": 0, "rejected": 0,
                       "hard_iron_used": 0, "hard_iron_rejected": 0, "restarts": 0}
        self.disturbed = False

    # ------------------------------------------------------------------ state
    @property
    def variance(self) -> float:
        """Variance of psi (rad^2)."""
        return float(self.kf.P[0, 0])

    def _predict_cov(self, t_s: float) -> None:
        """Propagate the error covariance to t_s, equations (2)-(3)."""
        if self._t_pred is None:
            self._t_pred = t_s
            return
        T = t_s - self._t_pred
        if T <= 0.0:
            return
        self._t_pred = t_s
        c = self.config
        F = np.eye(5)
        Q = np.zeros((5, 5))
        if self.has_gyro:
            qg = c.gyro_noise_rad_rt_s**2
            qb = c.gyro_bias_rw_rad_s_rt_s**2
            F[0, 1] = -T
            Q[:2, :2] = [[qg * T + qb * T**3 / 3.0, -qb * T**2 / 2.0],
                         [-qb * T**2 / 2.0, qb * T]]
        else:
            Q[0, 0] = c.no_gyro_heading_rw_rad_rt_s**2 * T
        if self.estimate_hard_iron:
            Q[2:, 2:] = np.eye(3) * (c.hard_iron_rw_ut_rt_s**2 * T)
        # x = F x (x = 0 between updates);  P = F P F' + Q
        self.kf.predict(F=F, Q=Q)

    def _inject(self) -> None:
        """Move the error estimate into the nominal state and reset it."""
        x = self.kf.x[:, 0]
        self.psi = float(wrap_angle(self.psi + float(x[0])))
        self.bias += float(x[1])
        self.hard_iron = self.hard_iron + x[2:]
        self.kf.x = np.zeros((5, 1))

    def propagate(self, t_s: float, dt_s: float, gyro: Vec3 | None, up_b: Vec3) -> None:
        """One IMU sample: integrate the heading with the gyro (if any)."""
        if gyro is None:
            return
        if not self.has_gyro:
            self.has_gyro = True
            self.kf.P[1, 1] = self.config.gyro_bias_sigma0_rad_s**2
        if self.estimate_hard_iron:
            self._pairs.gyro(dt_s, gyro)
        rate = azimuth_rate(gyro, up_b, self.axis_b) - self.bias
        self._psi_gyro += rate * dt_s
        if self.initialized:
            # psi <- psi + (dpsi/dt - b) dt
            self.psi = float(wrap_angle(self.psi + rate * dt_s))
        if self._t_pred is not None and t_s - self._t_pred >= 0.05:
            self._predict_cov(t_s)

    def start_unreferenced(self, t_s: float) -> None:
        """No magnetometer: start at psi = 0 with an unknown absolute heading."""
        if self.initialized:
            return
        self.initialized = True
        self.psi = 0.0
        self.kf.P[0, :] = 0.0
        self.kf.P[:, 0] = 0.0
        self.kf.P[0, 0] = math.pi**2
        self._t_pred = t_s

    # ------------------------------------------------------------------ magnetometer
    def _hard_iron_pair(self, t_s: float, field_ut: Vec3) -> None:
        """Equation (1) of magcal.py as a 3-D measurement of the hard-iron error."""
        pair = self._pairs.pair(t_s, field_ut)
        if pair is None:
            return
        z_raw, hm = pair
        self._predict_cov(t_s)
        H = np.zeros((3, 5))
        H[:, 2:] = hm
        R = np.eye(3) * (2.0 * self.config.hard_iron_pair_sigma_ut**2)
        z = (z_raw - hm @ self.hard_iron).reshape(3, 1)  # innovation of the nominal state
        S = H @ self.kf.P @ H.T + R
        if float(z[:, 0] @ np.linalg.solve(S, z[:, 0])) > self.config.hard_iron_gate_chi2:
            self.counts["hard_iron_rejected"] += 1
            return
        self.kf.x = np.zeros((5, 1))
        self.kf.update(z, R=R, H=H)  # Joseph form
        self._inject()
        self.counts["hard_iron_used"] += 1

    def _reference(self, t_s: float, raw_ut: Vec3, up_b: Vec3, steady: bool) -> None:
        """Learnt references: the medians of |m - h| and dip over the last
        `mag_reference_window_s` of gyro-consistent samples (one every 0.2 s), each sample
        corrected with the current hard-iron estimate h (it stores the raw field and the up
        vector), not with the one of its own time."""
        c = self.config
        if c.mag_norm_ut > 0 or not steady:
            return
        buf = self._ref_buf
        if buf and t_s - buf[-1][0] < 0.2:
            return
        buf.append((t_s, raw_ut, up_b))
        while t_s - buf[0][0] > c.mag_reference_window_s:
            buf.popleft()
        if len(buf) >= 5 and buf[-1][0] - buf[0][0] >= min(c.mag_reference_s,
                                                             c.mag_reference_window_s):
            self.ref_norm_ut, self.ref_dip_rad = self._medians(buf)
            self.ref_ready = True
            if self._ref_at_start is not None:
                n0, d0 = self._medians(self._ref_at_start)
                dip_tol = math.radians(c.mag_dip_tolerance_deg)
                if (abs(self.ref_norm_ut - n0) > 2.0 * c.mag_norm_tolerance_ut
                        or abs(self.ref_dip_rad - d0) > 2.0 * dip_tol):
                    self._ref_changed = True

    def _medians(self, samples: Iterable[tuple[float, Vec3, Vec3]]) -> tuple[float, float]:
        """Upper medians of |f| (uT) and dip (rad) of stored (t, raw m, up_b) samples, with
        f = m - h for the current hard-iron estimate h: |f| and dip = asin(-f.u / |f|)."""
        rows = list(samples)
        f = np.array([r[1] for r in rows]) - self.hard_iron
        u = np.array([r[2] for r in rows])
        norms = np.sqrt(np.einsum("ij,ij->i", f, f))
        dips = np.arcsin(np.clip(-np.einsum("ij,ij->i", f, u) / norms, -1.0, 1.0))
        k = len(rows) // 2
        return float(np.partition(norms, k)[k]), float(np.partition(dips, k)[k])

    def mag_update(self, t_s: float, field_t: Vec3, up_b: Vec3) -> MagResult:
        """One magnetometer sample (tesla, body frame) with the current up vector."""
        c = self.config
        raw = (field_t[0] * 1e6, field_t[1] * 1e6, field_t[2] * 1e6)  # uT
        if self.estimate_hard_iron:
            self._hard_iron_pair(t_s, raw)
        hi = self.hard_iron
        field = (raw[0] - float(hi[0]), raw[1] - float(hi[1]), raw[2] - float(hi[2]))
        norm_ut = math.sqrt(_dot(field, field))
        psi_m = mag_heading(field, up_b, self.axis_b)
        if psi_m is None or norm_ut < 1.0:
            return MagResult("rejected", "field vertical or zero")
        dip = math.asin(max(-1.0, min(1.0, -_dot(field, up_b) / norm_ut)))
        # gyro consistency over the window
        self._hist.append((t_s, psi_m, self._psi_gyro))
        while self._hist and t_s - self._hist[0][0] > c.mag_window_s:
            self._hist.popleft()
        gyro_dev = 0.0
        checked = False
        if self.has_gyro and t_s - self._hist[0][0] >= 0.5 * c.mag_window_s:
            _, m0, g0 = self._hist[0]
            gyro_dev = abs(float(wrap_angle((psi_m - m0) - (self._psi_gyro - g0))))
            checked = True
        steady = gyro_dev <= math.radians(c.mag_gyro_tolerance_deg) and (
            checked or not self.has_gyro)
        self._reference(t_s, raw, up_b, steady)
        score = gyro_dev / math.radians(c.mag_gyro_tolerance_deg) if self.has_gyro else 0.0
        reason = "gyro disagreement" if score > 1.0 else ""
        if self.ref_ready:
            s_norm = abs(norm_ut - self.ref_norm_ut) / c.mag_norm_tolerance_ut
            s_dip = abs(dip - self.ref_dip_rad) / math.radians(c.mag_dip_tolerance_deg)
            if s_norm > score:
                score, reason = s_norm, "field magnitude"
            if s_dip > score:
                score, reason = s_dip, "inclination"
        self.disturbed = score > 1.0
        if not self.referenced:
            return self._start(t_s, psi_m, score, checked, self._mag_h(field, up_b))
        if self._ref_at_start is None and self.ref_ready:
            self._ref_at_start = list(self._ref_buf)
        H = None
        if self._ref_changed:
            # the field now taken for the Earth's would have been rejected by the references
            # the heading was learnt with: that heading came from a disturbance. Forget its
            # certainty and its ties to b and h (the bias, learnt from heading changes, and
            # the hard iron, from the gyro, stay), so the new field re-starts it.
            self._ref_changed = False
            self._ref_at_start = list(self._ref_buf)
            H = self._mag_h(field, up_b)
            P = self.kf.P
            var = max(self.variance, c.mag_sigma_rad**2 + float(H[0, 2:] @ P[2:, 2:] @ H[0, 2:]))
            P[0, :] = 0.0
            P[:, 0] = 0.0
            P[0, 0] = var
            self.counts["restarts"] += 1
        if self._t_last_update is not None and t_s - self._t_last_update < c.mag_update_period_s:
            return MagResult("skipped", "rate", score)
        if score > 2.0:
            self.counts["rejected"] += 1
            return MagResult("rejected", reason, score)
        self._predict_cov(t_s)
        if H is None:
            H = self._mag_h(field, up_b)
        r = c.mag_sigma_rad**2 * (score**4 if score > 1.0 else 1.0)
        z = float(wrap_angle(psi_m - self.psi))
        s_innov = float((H @ self.kf.P @ H.T)[0, 0]) + r
        if z * z / s_innov > c.mag_gate_chi2:
            self.counts["rejected"] += 1
            return MagResult("rejected", "innovation gate", score)
        # K = P H' (H P H' + R)^-1;  dx = K z;  P = (I-KH) P (I-KH)' + K R K'  (Joseph)
        self.kf.x = np.zeros((5, 1))
        self.kf.update(np.array([[z]]), R=np.array([[r]]), H=H)
        self._inject()
        self._t_last_update = t_s
        status = "downweighted" if score > 1.0 else "accepted"
        self.counts[status] += 1
        return MagResult(status, reason, score)

    def _mag_h(self, field: Vec3, up_b: Vec3) -> NDArray[np.float64]:
        """H = [1, 0, d psi_mag / d field] of a magnetometer heading (the hard-iron part
        zero when h is not estimated)."""
        H = np.zeros((1, 5))
        H[0, 0] = 1.0
        if self.estimate_hard_iron and self.has_gyro:
            jac = field_heading_jacobian(field, up_b)
            if jac is not None:
                H[0, 2:] = jac
        return H

    def _start(self, t_s: float, psi_m: float, score: float, checked: bool,
               H: NDArray[np.float64]) -> MagResult:
        """Start (or, after a start without magnetometer, reference) the heading: the
        circular mean of psi_mag - psi_gyro over the first `mag_reference_s` of samples that
        agree with the gyro and the references, carried to now by the gyro. If none do
        within `mag_start_timeout_s` (every sample disturbed), the mean of all samples, with
        their circular spread added to the variance."""
        c = self.config
        if self._init_t0 is None:
            self._init_t0 = t_s
        d = psi_m - self._psi_gyro
        cd, sd = math.cos(d), math.sin(d)
        self._init_all = (self._init_all[0] + cd, self._init_all[1] + sd, self._init_all[2] + 1)
        if score <= 1.0 and (checked or not self.has_gyro):
            self._init_sum = (self._init_sum[0] + cd, self._init_sum[1] + sd)
            self._init_n += 1
        elapsed = t_s - self._init_t0
        if elapsed >= c.mag_reference_s and self._init_n >= 5:
            sx, sy, spread = self._init_sum[0], self._init_sum[1], 0.0
        elif elapsed >= max(c.mag_start_timeout_s, c.mag_reference_s) and self._init_all[2] >= 5:
            sx, sy, n = self._init_all
            rbar = min(1.0, math.hypot(sx, sy) / n)
            spread = -2.0 * math.log(max(rbar, 1e-6))  # circular variance (rad^2)
        else:
            return MagResult("skipped", "starting", score)
        self.initialized = True
        self.referenced = True
        self.psi = float(wrap_angle(math.atan2(sy, sx) + self._psi_gyro))
        self._start_covariance(t_s, H, spread)
        self._t_last_update = t_s
        return MagResult("init", "" if spread == 0.0 else "all samples disturbed", score)

    def _start_covariance(self, t_s: float, H: NDArray[np.float64], spread: float) -> None:
        """Covariance of the heading just taken from the magnetometer: psi_hat = psi +
        v + J d_h, so var = sigma^2 + spread + J P_h J', cov(d_psi, d_h) = -J P_h (no tie
        to b)."""
        c = self.config
        P = self.kf.P
        j = H[0, 2:]
        ph = P[2:, 2:]
        P[0, :] = 0.0
        P[:, 0] = 0.0
        P[0, 0] = min(c.mag_sigma_rad**2 + spread + float(j @ ph @ j), math.pi**2)
        P[0, 2:] = -(j @ ph)
        P[2:, 0] = P[0, 2:]
        if self._t_pred is None:
            self._t_pred = t_s
