"""The multi-level fusion filter: one extended Kalman filter (filterpy) over VIO, PDR and
every absolute fix.

State (all in `map`):

    x = [p_x, p_y, theta, delta, b_L, mu, b_x, b_y, v_x, v_y, m_x, m_y, m_yaw, b_yaw, w]

* p: the device (base_link) position (m);
* theta: yaw of the map <- odom rotation (rad): device yaw in map = yaw_vio + theta, and
  the `map -> odom` correction is (theta, p - R(theta) p_vio);
* delta: yaw of the map <- pdr_odom rotation (rad): magnetic declination, the floor plan's
  orientation and the PDR heading's slow errors; device yaw in map = yaw_pdr + delta;
* b_L: additive step-length bias (m): true length = L_model + b_L;
* mu: walking direction minus the walking axis' azimuth (rad): how the phone is held;
* b = (b_x, b_y): the plane matcher's slowly varying error (m): its fixes come from the
  same planes for tens of metres, so their errors are one offset shared over that time,
  not independent noise (four old walls 0.5 m off give 0.5 m off fixes for a minute);
  a first-order Gauss-Markov process, b' = e^(-dt/tau_b) b, steady-state sigma s_b;
* v = (v_x, v_y): VIO's slowly varying error per metre walked (m/m): a scale error and
  slow drift make VIO's displacements off by a vector that changes over tens of metres,
  not by white noise; learnt while fixes come, it keeps correcting the displacements
  between them. Gauss-Markov like b (tau_v, steady-state sigma s_v);
* m = (m_x, m_y), m_yaw: the marker locator's slowly varying error: its heading comes from
  a tracker that carries the last confident tag heading with a biased gyro, so its fixes
  are off by a heading offset m_yaw for tens of seconds, and their positions by g m_yaw
  (g = cov(p, yaw) / var(yaw) of the fix itself, the lever arm), plus a small position
  offset m. Gauss-Markov like b (tau_m, s_m, s_myaw);
* b_yaw: the plane matcher's slowly varying yaw error (off by default);
* w: the rate of theta, minus VIO's yaw-rate bias (rad/s): VIO's odom turns against the
  world at a slowly varying rate, so theta follows it while VIO carries the heading,
  theta <- theta + w dt; learnt while yaw fixes come, it keeps turning theta through the
  gaps between them. Gauss-Markov (tau_w, s_w); off by default (s_w = 0).

Prediction (the motion model) comes from whichever input covers the time:

* VIO (when present and plausible): each pair of consecutive `/vio/odom` poses gives the
  displacement d_odom, rotated into map by theta ("use pose differences": VIO's absolute
  covariance grows without bound and is not used as a measurement):

      p <- p + R(theta) d_odom + v |d_odom|                                         (1)
      F = I + dR(theta)/dtheta d_odom e_theta' + |d_odom| (e_px e_vx' + e_py e_vy')
      Q_p = (q_d |d_odom| + q_t dt + (sigma_2 - sigma_1)^2) I2   (VIO drift density per
            metre and per second, plus the growth of VIO's own reported sigma)
      Q_theta = q_theta dt + (k_turn |d_yaw|)^2

* PDR (the fallback while VIO is missing, stale or jumped), per step k for the part of
  its interval that VIO did not cover (fraction phi):

      p <- p + phi (L_k + b_L) [cos(a), sin(a)],  a = psi_k + delta + mu             (2)
      F: dp/db_L = phi [cos a, sin a], dp/ddelta = dp/dmu = phi (L_k + b_L) [-sin a, cos a]
      Q_p = R(a) diag(phi (s_L^2 + (k_L L)^2), phi (L s_psi)^2) R(a)'

* time: random walks of theta, delta, b_L and mu, the decay of b and v
  (F_b = e^(-dt/tau_b), Q_b = s_b^2 (1 - e^(-2 dt/tau_b)), likewise v); with neither VIO
  nor IMU the position grows by the "blind" random walk (a pedestrian could be walking
  anywhere), with IMU but no steps by the small "still" random walk.

Measurements (each is a filterpy EKF update, Joseph form):

* absolute fixes (`/plane_matcher/fix`, `/marker_locator/fix`, `/relocalization/fix`):
  z = [x, y] (+ yaw when given with a finite variance), h = [p_x, p_y, yaw_vio + theta]
  (or yaw_pdr + delta without VIO), plus the source's bias states (b for the plane
  matcher's; m + g m_yaw, yaw + m_yaw for the marker locator's); R is the fix's full
  (x, y, yaw) covariance with its cross terms; each gated by its own Mahalanobis
  threshold d^2 = y' S^-1 y <= chi2.ppf(gate_prob, dim z), an accepted one Huber-weighted
  (R inflated until d^2 meets chi2.ppf(fix_robust_prob, dim z)); the per-source adaptive
  R scale follows accepted fixes only; re-acquisition needs an independent source or
  VIO-carried motion and keeps theta, but a hypothesis resting on one source alone is
  overturned by an independent source consistent with itself over VIO motion (with its
  yaw when that follows VIO's turns); a fix that arrives late is moved to now by the
  filter's own motion since its stamp;
* PDR calibration, per step while VIO covered the step's interval (it does not move p):

      z = [L_k, psi_k, psi_k]
      h = [|d_odom| - b_L, beta + theta - delta - mu, psi_vio + theta - delta]        (3)

  where d_odom is the VIO displacement over the step, beta its direction, psi_vio the
  walking axis' azimuth in odom; the two heading rows share the PDR heading noise. This
  learns b_L, mu and delta while VIO is there, so PDR takes over calibrated when it stops.

Nothing is published before the first accepted fix (`initialized`); until then the state
is undefined, never a guess shown as certain."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray
from scipy.stats import chi2

from indoorloc_core.geometry import wrap_angle

FloatArray = NDArray[np.float64]

PX, PY, TH, DL, BL, MU, BX, BY, VX, VY, MX, MY, MT, BT, WT = range(15)
DIM = 15
#: the source whose fixes carry the slowly varying offset b
BIASED_SOURCE = "plane_matcher"
SOURCES = ("plane_matcher", "marker_locator", "relocalization")
#: per source, its bias states: (x, y) position offset, yaw offset (None: none)
SOURCE_BIAS: dict[str, tuple[tuple[int, int] | None, int | None]] = {
    "plane_matcher": ((BX, BY), BT),
    "marker_locator": ((MX, MY), MT),
    "relocalization": (None, None),
}


def _source_bias_states(source: str) -> tuple[int, ...]:
    """A source's bias states: its position pair, then its yaw state (those it has)."""
    pos_b, yaw_b = SOURCE_BIAS[source]
    return (*(pos_b or ()), *(() if yaw_b is None else (yaw_b,)))


#: every source's bias states (the rows `_couple_bias` carries into a state taken from a fix)
SOURCE_BIAS_STATES: tuple[int, ...] = tuple(
    i for source in SOURCE_BIAS for i in _source_bias_states(source))

#: the bias states whose sigma `marker_bias_from_data` learns (`_learn_bias`)
LEARNT_BIAS_SOURCE = "marker_locator"


@dataclass
class PersistentOffset:
    """How large a source's persistent offset is, from its residuals `r` against the
    filter's prediction: each with the variance `var` of its own noise (independent from
    fix to fix) and `ref_var` of the prediction (the filter's own error, common to nearby
    fixes). An exponentially weighted mean over `tau_s` (weights w = e^(-age / tau_s)):

        r_bar = sum(w r) / sum(w)
        sigma^2 = max(r_bar^2 - sum(w^2 var) / sum(w)^2 - sum(w ref_var) / sum(w), 0)

    (covariance matching: the part of the mean residual that neither the fixes' noise,
    averaged down, nor the filter's own uncertainty, not averaged down, explains)."""

    tau_s: float
    sw: float = 0.0
    swr: float = 0.0
    sw2v: float = 0.0
    swq: float = 0.0
    t_ns: int | None = None

    def add(self, t_ns: int, r: float, var: float, ref_var: float) -> None:
        a = 1.0 if self.t_ns is None else math.exp(-max(t_ns - self.t_ns, 0) * 1e-9
                                                    / self.tau_s)
        self.sw = a * self.sw + 1.0
        self.swr = a * self.swr + r
        self.sw2v = a * a * self.sw2v + var
        self.swq = a * self.swq + ref_var
        self.t_ns = t_ns if self.t_ns is None else max(self.t_ns, t_ns)

    def sigma(self) -> float:
        if self.sw <= 0.0:
            return 0.0
        mean = self.swr / self.sw
        explained = self.sw2v / (self.sw * self.sw) + self.swq / self.sw
        return math.sqrt(max(mean * mean - explained, 0.0))


@dataclass(frozen=True)
class FusionConfig:
    """Noise figures, gates and timeouts of the fusion filter (each a node parameter)."""

    vio_pos_noise_m_per_sqrt_m: float = 0.06
    vio_pos_noise_m_per_sqrt_s: float = 0.005
    vio_yaw_noise_rad_per_sqrt_s: float = math.radians(0.15)
    vio_yaw_noise_per_rad: float = 0.005
    vio_max_speed_mps: float = 3.0
    vio_max_yaw_rate_rps: float = 4.0
    vio_timeout_s: float = 0.5
    vio_jump_yaw_sigma_rad: float = math.radians(3.0)
    vio_reset_yaw_tolerance_rad: float = math.radians(10.0)
    step_length_sigma_m: float = 0.08
    step_length_fraction: float = 0.1
    step_heading_sigma_rad: float = math.radians(3.0)
    pdr_heading_rw_rad_per_sqrt_s: float = math.radians(0.2)
    length_bias_rw_m_per_sqrt_s: float = 0.002
    mount_rw_rad_per_sqrt_s: float = math.radians(0.05)
    still_pos_noise_m_per_sqrt_s: float = 0.03
    blind_pos_noise_m_per_sqrt_s: float = 1.5
    calib_length_sigma_m: float = 0.08
    calib_direction_sigma_rad: float = math.radians(4.0)
    calib_axis_sigma_rad: float = math.radians(2.0)
    magnetic_declination_rad: float = 0.0
    heading_offset_sigma0_rad: float = math.radians(20.0)
    length_bias_sigma0_m: float = 0.15
    mount_sigma0_rad: float = math.radians(15.0)
    fix_min_sigma_m: float = 0.02
    fix_min_yaw_sigma_rad: float = math.radians(0.5)
    fix_max_yaw_sigma_rad: float = math.radians(45.0)
    fix_max_age_s: float = 2.0
    init_baseline_m: float = 3.0
    fix_correlation_time_s: float = 1.0
    reacquire_after_rejections: int = 5
    reacquire_quiet_s: float = 10.0
    start_confirm_s: float = 10.0
    fix_adaptive_window: float = 20.0
    fix_max_cov_scale: float = 100.0
    plane_bias_sigma_m: float = 0.2
    plane_bias_time_s: float = 30.0
    plane_yaw_bias_sigma_rad: float = 0.0
    marker_bias_sigma_m: float = 0.1
    marker_yaw_bias_sigma_rad: float = math.radians(10.0)
    marker_bias_time_s: float = 30.0
    marker_bias_from_data: bool = False
    fix_robust_prob: float = 0.95
    reacquire_confirm_m: float = 0.3
    vio_drift_sigma: float = 0.02
    vio_drift_time_s: float = 25.0
    vio_yaw_rate_bias_sigma_rad_s: float = 0.0
    vio_yaw_rate_bias_time_s: float = 300.0
    gate_prob_plane_matcher: float = 0.999
    gate_prob_marker_locator: float = 0.999
    gate_prob_relocalization: float = 0.999


@dataclass(frozen=True)
class VioPose:
    """One /vio/odom sample, reduced to what the filter needs."""

    t_ns: int
    x: float
    y: float
    z: float
    yaw: float  # ZYX yaw of base_link in odom
    axis_yaw: float  # azimuth of the walking axis in odom
    sigma_xy: float  # reported position sigma (m), for its growth


@dataclass(frozen=True)
class Fix:
    """An absolute pose in map: position, and yaw if `yaw_var` is finite."""

    t_ns: int
    x: float
    y: float
    z: float
    yaw: float
    cov_xy: FloatArray  # 2x2
    yaw_var: float  # rad^2, math.inf when the fix gives no yaw
    z_var: float
    cov_xy_yaw: FloatArray | None = None  # (2,) cov(x, yaw), cov(y, yaw); None: 0


@dataclass(frozen=True)
class PdrHeading:
    """The PDR's heading at some time: device yaw and walking-axis heading in pdr_odom."""

    device_yaw: float
    walk_heading: float
    var: float  # variance of the heading filter (rad^2)
    referenced: bool  # relative to magnetic east (a magnetometer is in use)


@dataclass(frozen=True)
class _Seen:
    """What VIO saw at a rejected fix's stamp: its odom position, the VIO frame epoch
    (counted gaps, jumps, resets: positions of different epochs are not comparable) and the
    theta the fix's yaw implies (yaw_fix - yaw_vio; nan without either) with its variance."""

    odom: FloatArray | None
    epoch: int
    theta: float
    theta_var: float


@dataclass
class FixResult:
    """What became of one fix: accepted / rejected (gate) / initialized / dropped."""

    status: str
    d2: float = 0.0
    threshold: float = 0.0
    reason: str = ""


class _Ekf(ExtendedKalmanFilter):  # type: ignore[misc]
    """filterpy's EKF with an explicit nonlinear prediction."""

    x: FloatArray
    P: FloatArray

    def predict_with(self, x_new: FloatArray, F: FloatArray, Q: FloatArray) -> None:
        # x = f(x);  P = F P F' + Q
        p_old: FloatArray = np.asarray(self.P)
        p_new = F @ p_old @ F.T + Q
        self.x = x_new
        self.P = 0.5 * (p_new + p_new.T)
        self.x_prior = x_new.copy()
        self.P_prior = self.P.copy()


def _residual(angles: tuple[int, ...]) -> Callable[[FloatArray, FloatArray], FloatArray]:
    def res(a: FloatArray, b: FloatArray) -> FloatArray:
        y = np.asarray(a, float) - np.asarray(b, float)
        for i in angles:
            y[i] = wrap_angle(float(y[i]))
        return y

    return res


def _yaw_bias_offset(lever: FloatArray, m: float) -> tuple[FloatArray, FloatArray]:
    """A fix placed from a tag through a heading m too far: its position is off by
    (R(-m) - I) d, d = (-g_y, g_x) the device-to-tag offset as the fix saw it (g its lever
    arm, cov(p, yaw) / var(yaw)); returns that offset and its derivative in m,
    -J R(-m) d (J the 90 deg turn), which is g at m = 0 (the linear model p + g m)."""
    d = np.array([-lever[1], lever[0]])
    rd = _rot(-m) @ d
    return rd - d, np.array([rd[1], -rd[0]])


def _rot(a: float) -> FloatArray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


class FusionFilter:
    """See the module docstring. Feed it in time order: `vio()`, `step()`, `fix()`,
    `advance()`; read `pose()` and `map_to_odom()` once `initialized`."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config or FusionConfig()
        # `_learn_bias`: per learnt bias state, its sigma so far and its residuals' offset
        self._bias_learnt: dict[int, float] = {
            i: 0.0 for i in _source_bias_states(LEARNT_BIAS_SOURCE)}
        self._offsets: dict[int, PersistentOffset] = {}
        self.ekf = _Ekf(dim_x=DIM, dim_z=2)
        self.ekf.x = np.zeros(DIM)
        self.ekf.P = np.eye(DIM)
        self._init_bias(self.ekf.P)
        self.initialized = False
        self.theta_valid = False
        self.delta_valid = False
        self.init_ns = 0  # time of the (last) initialisation
        self.t_ns: int | None = None  # time the state refers to
        self.z_m = 0.0
        self.z_var = 1.0
        self.vio_last: VioPose | None = None
        self.vio_hist: deque[VioPose] = deque()
        self.applied_since_ns: int | None = None  # VIO deltas applied continuously since
        self.applied_until_ns: int | None = None
        self.pos_hist: deque[tuple[int, float, float]] = deque()
        self.pending: tuple[Fix, float, float, str] | None = None  # first fix, motion ref
        self.counts: dict[str, int] = {
            "vio_deltas": 0, "vio_gaps": 0, "vio_jumps": 0, "vio_resets": 0,
            "steps_predicted": 0, "steps_calibrated": 0,
        }
        self.fix_counts: dict[str, dict[str, int]] = {
            s: {"accepted": 0, "rejected": 0, "dropped": 0, "reacquired": 0, "downweighted": 0}
            for s in SOURCES
        }
        self.gates = {s: getattr(self.config, f"gate_prob_{s}") for s in SOURCES}
        self._last_fix_ns: dict[str, int] = {}
        self.fix_scale: dict[str, list[float]] = {}  # per source: [xy, yaw] R scale
        self._rejected: dict[str, list[tuple[Fix, FloatArray, FloatArray, FloatArray,
                                            _Seen]]] = {}
        self._recent_rejected: deque[tuple[str, Fix, FloatArray, FloatArray, FloatArray,
                                           _Seen]] = deque()
        # the sources whose fixes the current position hypothesis rests on (an accepted fix
        # since the last start or restart): one source alone is unconfirmed
        self.support: set[str] = set()
        # sources whose unconfirmed hypothesis an independent source overturned: they may
        # come back only as confirmed (accepted by the new state, or the ordinary rules)
        self._overturned: set[str] = set()
        # the outputs are withheld until the start is confirmed (`_release`)
        self.released = False
        self.last_mode = "waiting"

    # ================================================================== helpers
    @property
    def x(self) -> FloatArray:
        return np.asarray(self.ekf.x)

    @property
    def P(self) -> FloatArray:
        return np.asarray(self.ekf.P)

    def _predict(self, x_new: FloatArray, F: FloatArray, Q: FloatArray) -> None:
        self.ekf.predict_with(x_new, F, Q)

    def _update(self, z: FloatArray, h: FloatArray, H: FloatArray, R: FloatArray,
                angles: tuple[int, ...]) -> None:
        # K = P H' (H P H' + R)^-1;  x = x + K (z - h);  P = (I-KH) P (I-KH)' + K R K'
        self.ekf.update(z, HJacobian=lambda _x: H, Hx=lambda _x: h, R=R,
                        residual=_residual(angles))
        self.ekf.P = 0.5 * (self.ekf.P + self.ekf.P.T)
        x = self.ekf.x
        for i in (TH, DL, MU):
            x[i] = wrap_angle(float(x[i]))

    def _gauss_markov_cfg(self) -> list[tuple[tuple[int, ...], float, float]]:
        """(state indices, configured steady-state sigma, correlation time) of every
        Gauss-Markov state: the plane bias b (position) and b_yaw, VIO's drift v, the marker
        bias m (position) and m_yaw, VIO's yaw-rate bias w."""
        c = self.config
        return [((BX, BY), c.plane_bias_sigma_m, c.plane_bias_time_s),
                ((BT,), c.plane_yaw_bias_sigma_rad, c.plane_bias_time_s),
                ((VX, VY), c.vio_drift_sigma, c.vio_drift_time_s),
                ((MX, MY), c.marker_bias_sigma_m, c.marker_bias_time_s),
                ((MT,), c.marker_yaw_bias_sigma_rad, c.marker_bias_time_s),
                ((WT,), c.vio_yaw_rate_bias_sigma_rad_s, c.vio_yaw_rate_bias_time_s)]

    def _gauss_markov_table(self) -> list[tuple[tuple[int, ...], float, float]]:
        """`_gauss_markov_cfg` with the marker bias states' sigmas as learnt: with
        `marker_bias_from_data`, what the marker fixes have shown (`_learn_bias`), at most
        the configured sigma."""
        if not self.config.marker_bias_from_data:
            return self._gauss_markov_cfg()
        return [(idx, min(sig, self._bias_learnt[idx[0]]) if idx[0] in self._bias_learnt
                 else sig, tau) for idx, sig, tau in self._gauss_markov_cfg()]

    def _gauss_markov(self) -> list[tuple[tuple[int, ...], float, float]]:
        """The rows of `_gauss_markov_table` with a correlation time (the modelled ones)."""
        return [o for o in self._gauss_markov_table() if o[2] > 0.0]

    def _bias_sigma(self, i: int) -> float:
        """Steady-state sigma of bias state i, from the one table of `_gauss_markov` (0 when
        it is not modelled)."""
        return next((sigma for idx, sigma, _ in self._gauss_markov() if i in idx), 0.0)

    def _record(self, t_ns: int) -> None:
        self.pos_hist.append((t_ns, float(self.x[PX]), float(self.x[PY])))
        while self.pos_hist and t_ns - self.pos_hist[0][0] > 5_000_000_000:
            self.pos_hist.popleft()

    def _vio_at(self, t_ns: int) -> VioPose | None:
        """The VIO pose at t_ns, interpolated in the history (None if not covered)."""
        h = self.vio_hist
        if not h or t_ns < h[0].t_ns or t_ns > h[-1].t_ns:
            return None
        lo, hi = 0, len(h) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if h[mid].t_ns <= t_ns:
                lo = mid
            else:
                hi = mid
        a, b = h[lo], h[hi]
        if b.t_ns == a.t_ns:
            return a
        f = (t_ns - a.t_ns) / (b.t_ns - a.t_ns)

        def ang(u: float, v: float) -> float:
            return float(wrap_angle(u + f * float(wrap_angle(v - u))))

        return VioPose(t_ns, a.x + f * (b.x - a.x), a.y + f * (b.y - a.y), a.z + f * (b.z - a.z),
                       ang(a.yaw, b.yaw), ang(a.axis_yaw, b.axis_yaw), a.sigma_xy)

    def vio_fresh(self, t_ns: int) -> bool:
        """VIO is driving the prediction at t_ns."""
        return (self.vio_last is not None and self.theta_valid
                and (t_ns - self.vio_last.t_ns) * 1e-9 <= self.config.vio_timeout_s)

    # ================================================================== time
    def _release(self, t_ns: int) -> None:
        """Publish from now on once the start is confirmed: a fix of a second source was
        accepted with it (`support`), or `start_confirm_s` passed since the start with no
        fix of another source rejected against it in that time (an independent source that
        disagrees gets that long to overturn it first, `_overturn`). Once released, the
        outputs stay on (a restart or an overturn later does not withhold them)."""
        if self.released or not self.initialized:
            return
        c = self.config
        if len(self.support) >= 2:
            self.released = True
            return
        if (t_ns - self.init_ns) * 1e-9 < c.start_confirm_s:
            return
        self.released = not any(
            src not in self.support and (t_ns - rec.t_ns) * 1e-9 <= c.start_confirm_s
            for src, rec, *_ in self._recent_rejected)

    def advance(self, t_ns: int, imu_fresh: bool) -> None:
        """Random walks from the filter time to t_ns (no-op before the first fix)."""
        if not self.initialized or self.t_ns is None:
            self.t_ns = t_ns if self.t_ns is None else max(self.t_ns, t_ns)
            return
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0.0:
            return
        self.t_ns = t_ns
        c = self.config
        q = np.zeros(DIM)
        vio = self.vio_fresh(t_ns)
        if vio:
            self.last_mode = "vio"
        elif imu_fresh and self.delta_valid:
            q[PX] = q[PY] = c.still_pos_noise_m_per_sqrt_s**2 * dt
            self.last_mode = "pdr"
        else:
            q[PX] = q[PY] = c.blind_pos_noise_m_per_sqrt_s**2 * dt
            self.last_mode = "blind"
        q[TH] = c.vio_yaw_noise_rad_per_sqrt_s**2 * dt
        q[DL] = c.pdr_heading_rw_rad_per_sqrt_s**2 * dt
        q[BL] = c.length_bias_rw_m_per_sqrt_s**2 * dt
        q[MU] = c.mount_rw_rad_per_sqrt_s**2 * dt
        # b <- e^(-dt/tau_b) b, v <- e^(-dt/tau_v) v, m <- e^(-dt/tau_m) m, the rest
        # unchanged;  P = F P F' + Q
        F = np.eye(DIM)
        x = self.x.copy()
        if vio and c.vio_yaw_rate_bias_sigma_rad_s > 0.0:
            # theta <- theta + w dt: odom turns at VIO's yaw-rate bias while VIO carries it
            x[TH] += x[WT] * dt
            F[TH, WT] = dt
        for idx, sigma, tau in self._gauss_markov():
            phi = math.exp(-dt / tau)  # first-order Gauss-Markov
            for i in idx:
                F[i, i] = phi
                x[i] *= phi
                q[i] = sigma**2 * (1.0 - phi * phi)
        self._predict(x, F, np.diag(q))
        self._record(t_ns)
        self._release(t_ns)

    # ================================================================== VIO
    def vio(self, pose: VioPose, pdr: PdrHeading | None, imu_fresh: bool) -> str:
        """One VIO pose; returns what it was used for ("delta", "gap", "jump", "start",
        "reset", "held": not applied)."""
        c = self.config
        prev = self.vio_last
        self.vio_last = pose
        self.vio_hist.append(pose)
        while self.vio_hist and pose.t_ns - self.vio_hist[0].t_ns > 10_000_000_000:
            self.vio_hist.popleft()
        if prev is None:
            self.applied_since_ns = None
            self._maybe_start_theta(pose, pdr)
            return "start"
        dt = (pose.t_ns - prev.t_ns) * 1e-9
        d = np.array([pose.x - prev.x, pose.y - prev.y])
        dist = float(np.hypot(d[0], d[1]))
        dyaw = float(wrap_angle(pose.yaw - prev.yaw))
        if dt > c.vio_timeout_s:
            self.counts["vio_gaps"] += 1
            self.vio_hist.clear()
            self.vio_hist.append(pose)
            self.applied_since_ns = None
            if self.initialized and self.theta_valid and pdr is not None and self._pdr_at_prev:
                # same odom frame after the gap? VIO's yaw change against the PDR's
                d_pdr = float(wrap_angle(pdr.device_yaw - self._pdr_at_prev))
                if abs(float(wrap_angle(dyaw - d_pdr))) > c.vio_reset_yaw_tolerance_rad:
                    self.counts["vio_resets"] += 1
                    self.theta_valid = False
            if self.initialized and not self.theta_valid:
                self._maybe_start_theta(pose, pdr)
            if self.initialized and self.theta_valid and not imu_fresh:
                # no PDR covered the gap: VIO's own displacement is the best there is
                self._apply_delta(pose, prev, d, dist, dyaw, gap=True)
            self._pdr_at_prev = pdr.device_yaw if pdr is not None else None
            return "gap"
        if self._jumped(dt, dist, dyaw):
            # a jump of the odom frame: the device did not move that far, the frame did
            self.counts["vio_jumps"] += 1
            self.vio_hist.clear()
            self.vio_hist.append(pose)
            self.applied_since_ns = None
            if self.initialized and self.theta_valid:
                self.advance(pose.t_ns, imu_fresh)
                # theta <- theta - d_yaw (the reading jumped, not the device)
                x = self.x.copy()
                x[TH] = wrap_angle(float(x[TH]) - dyaw)
                q = np.zeros(DIM)
                q[TH] = c.vio_jump_yaw_sigma_rad**2 + (c.vio_max_yaw_rate_rps * dt) ** 2
                q[PX] = q[PY] = (c.vio_max_speed_mps * dt) ** 2
                self._predict(x, np.eye(DIM), np.diag(q))
            self._pdr_at_prev = pdr.device_yaw if pdr is not None else None
            return "jump"
        self._pdr_at_prev = pdr.device_yaw if pdr is not None else None
        if not self.initialized:
            return "held"
        if not self.theta_valid:
            self._maybe_start_theta(pose, pdr)
            self.applied_since_ns = None
            return "held"
        self._apply_delta(pose, prev, d, dist, dyaw, gap=False)
        return "delta"

    _pdr_at_prev: float | None = None

    def _jumped(self, dt: float, dist: float, dyaw: float) -> bool:
        """Whether a VIO pose moved or turned faster than a person can since the one
        before it: a jump of the odom frame, not motion of the device."""
        c = self.config
        return (dist > c.vio_max_speed_mps * dt + 0.05
                or abs(dyaw) > c.vio_max_yaw_rate_rps * dt + 0.1)

    def _apply_delta(self, pose: VioPose, prev: VioPose, d: FloatArray, dist: float,
                     dyaw: float, gap: bool) -> None:
        c = self.config
        self.advance(pose.t_ns, True)
        dt = (pose.t_ns - prev.t_ns) * 1e-9
        th = float(self.x[TH])
        rd = _rot(th) @ d
        x = self.x.copy()
        x[PX] += rd[0] + x[VX] * dist  # p <- p + R(theta) d_odom + v |d_odom|   (1)
        x[PY] += rd[1] + x[VY] * dist
        F = np.eye(DIM)
        dr = np.array([[-math.sin(th), -math.cos(th)], [math.cos(th), -math.sin(th)]]) @ d
        F[PX, TH], F[PY, TH] = dr[0], dr[1]
        F[PX, VX] = F[PY, VY] = dist
        growth = max(pose.sigma_xy - prev.sigma_xy, 0.0)
        qp = (c.vio_pos_noise_m_per_sqrt_m**2 * dist + c.vio_pos_noise_m_per_sqrt_s**2 * dt
              + growth**2)
        if gap:
            qp += (0.1 * dist) ** 2
        q = np.zeros(DIM)
        q[PX] = q[PY] = qp
        q[TH] = (c.vio_yaw_noise_per_rad * abs(dyaw)) ** 2
        self._predict(x, F, np.diag(q))
        self.counts["vio_deltas"] += 1
        if self.applied_since_ns is None:
            self.applied_since_ns = prev.t_ns
        self.applied_until_ns = pose.t_ns
        self._record(pose.t_ns)

    def _maybe_start_theta(self, pose: VioPose, pdr: PdrHeading | None) -> None:
        """theta from the PDR heading: theta = yaw_pdr + delta - yaw_vio."""
        if not self.initialized or self.theta_valid or not self.delta_valid or pdr is None:
            return
        self._copy_angle(TH, DL, float(wrap_angle(pdr.device_yaw - pose.yaw)),
                         pdr.var + self.config.step_heading_sigma_rad**2)
        self.theta_valid = True

    def _copy_angle(self, dst: int, src: int, offset: float, extra_var: float) -> None:
        """state[dst] = state[src] + offset, with its covariance (the other angle's plus
        extra_var): the two become correlated as they are."""
        x = self.x.copy()
        P = self.P.copy()
        x[dst] = wrap_angle(float(x[src]) + offset)
        P[dst, :] = P[src, :]
        P[:, dst] = P[:, src]
        P[dst, dst] = P[src, src] + extra_var
        self.ekf.x, self.ekf.P = x, P

    # ================================================================== PDR steps
    def _covered(self, t0_ns: int, t1_ns: int) -> float:
        """Fraction of [t0, t1] over which VIO deltas moved the position."""
        if self.applied_since_ns is None or self.applied_until_ns is None or t1_ns <= t0_ns:
            return 0.0
        a = max(t0_ns, self.applied_since_ns)
        b = min(t1_ns, self.applied_until_ns)
        return max(0.0, (b - a) / (t1_ns - t0_ns))

    def step(self, t_ns: int, t_prev_ns: int, length_m: float, walk_heading: float,
             heading_var_growth: float, pdr: PdrHeading, now_ns: int, imu_fresh: bool) -> str:
        """One PDR step (its stamp, its interval's start, model length, walking heading
        in pdr_odom); returns "predicted", "calibrated" or "ignored"."""
        c = self.config
        if not self.initialized:
            return "ignored"
        if not self.delta_valid and self.theta_valid:
            v = self._vio_at(t_ns)
            if v is not None:
                # delta = theta + yaw_vio - yaw_pdr
                self._copy_angle(DL, TH, float(wrap_angle(v.axis_yaw - walk_heading)),
                                 pdr.var + c.step_heading_sigma_rad**2)
                self.delta_valid = True
        if not self.delta_valid:
            return "ignored"
        covered = self._covered(t_prev_ns, t_ns)
        if covered >= 0.95 and self.theta_valid:
            return self._calibrate(t_ns, t_prev_ns, length_m, walk_heading, heading_var_growth)
        # only the part of the interval after the filter started and not covered by VIO
        start = max(t_prev_ns, self.init_ns)
        if t_ns <= start:
            return "ignored"
        phi = (t_ns - start) / max(t_ns - t_prev_ns, 1) - covered
        if phi <= 0.05:
            return "ignored"
        self.advance(max(now_ns, self.t_ns or now_ns), imu_fresh)
        x = self.x.copy()
        a = walk_heading + float(x[DL]) + float(x[MU])
        length = max(length_m + float(x[BL]), 0.0)
        ca, sa = math.cos(a), math.sin(a)
        # p <- p + phi (L + b_L) [cos a, sin a]   (2)
        x[PX] += phi * length * ca
        x[PY] += phi * length * sa
        F = np.eye(DIM)
        F[PX, BL], F[PY, BL] = phi * ca, phi * sa
        F[PX, DL] = F[PX, MU] = -phi * length * sa
        F[PY, DL] = F[PY, MU] = phi * length * ca
        r = _rot(a)
        var_along = c.step_length_sigma_m**2 + (c.step_length_fraction * length_m) ** 2
        var_across = (length_m * c.step_heading_sigma_rad) ** 2
        qp = r @ np.diag([phi * var_along, phi * var_across]) @ r.T
        Q = np.zeros((DIM, DIM))
        Q[:2, :2] = qp
        Q[DL, DL] = max(heading_var_growth, 0.0)
        self._predict(x, F, Q)
        self.counts["steps_predicted"] += 1
        self._record(self.t_ns or now_ns)
        return "predicted"

    def _calibrate(self, t_ns: int, t_prev_ns: int, length_m: float, walk_heading: float,
                   heading_var_growth: float) -> str:
        c = self.config
        v0, v1 = self._vio_at(t_prev_ns), self._vio_at(t_ns)
        if v0 is None or v1 is None:
            return "ignored"
        d = np.array([v1.x - v0.x, v1.y - v0.y])
        dist = float(np.hypot(d[0], d[1]))
        if dist < 0.1:
            return "ignored"
        beta = math.atan2(d[1], d[0])
        f = 0.5
        axis = float(wrap_angle(v0.axis_yaw + f * float(wrap_angle(v1.axis_yaw - v0.axis_yaw))))
        x = self.x
        th, dl, bl, mu = float(x[TH]), float(x[DL]), float(x[BL]), float(x[MU])
        z = np.array([length_m, walk_heading, walk_heading])
        # h = [|d| - b_L, beta + theta - delta - mu, psi_vio + theta - delta]   (3)
        h = np.array([dist - bl, wrap_angle(beta + th - dl - mu), wrap_angle(axis + th - dl)])
        H = np.zeros((3, DIM))
        H[0, BL] = -1.0
        H[1, TH], H[1, DL], H[1, MU] = 1.0, -1.0, -1.0
        H[2, TH], H[2, DL] = 1.0, -1.0
        sh = c.step_heading_sigma_rad**2
        R = np.array([
            [c.calib_length_sigma_m**2 + (c.step_length_fraction * length_m) ** 2, 0.0, 0.0],
            [0.0, sh + c.calib_direction_sigma_rad**2, sh],
            [0.0, sh, sh + c.calib_axis_sigma_rad**2],
        ])
        if heading_var_growth > 0.0:
            q = np.zeros(DIM)
            q[DL] = heading_var_growth
            self._predict(self.x.copy(), np.eye(DIM), np.diag(q))
        y = _residual((1, 2))(z, h)
        S = H @ self.P @ H.T + R
        if float(y @ np.linalg.solve(S, y)) > chi2.ppf(0.9999, 3):
            return "ignored"  # a turn on the spot, a stumble: not a calibration sample
        self._update(z, h, H, R, (1, 2))
        self.counts["steps_calibrated"] += 1
        return "calibrated"

    # ================================================================== fixes
    def _motion_since(self, t_ns: int) -> FloatArray | None:
        """Estimated displacement from t_ns to now (from the position history)."""
        h = self.pos_hist
        if not h:
            return np.zeros(2)
        if t_ns >= h[-1][0]:
            return np.zeros(2)
        if t_ns < h[0][0]:
            return None
        for i in range(len(h) - 1, -1, -1):
            if h[i][0] <= t_ns:
                a, b = h[i], h[min(i + 1, len(h) - 1)]
                f = 0.0 if b[0] == a[0] else (t_ns - a[0]) / (b[0] - a[0])
                px = a[1] + f * (b[1] - a[1])
                py = a[2] + f * (b[2] - a[2])
                return np.array([h[-1][1] - px, h[-1][2] - py])
        return None

    def fix(self, source: str, fx: Fix, pdr: PdrHeading | None, pdr_dyaw_since: float,
            now_ns: int, imu_fresh: bool) -> FixResult:
        """An absolute fix from `source` (one of SOURCES). `pdr` is the PDR heading now and
        `pdr_dyaw_since` its change since the fix's stamp. The steps: covariance (`_fix_cov`),
        measurement model (`_fix_model`), gate, adaptation (`_adapt`, accepted fixes only),
        robust weighting (`_robust_scale`), update; a rejected fix may re-acquire
        (`_reacquire`)."""
        c = self.config
        counts = self.fix_counts[source]
        age = (now_ns - fx.t_ns) * 1e-9
        if age > c.fix_max_age_s:
            counts["dropped"] += 1
            return FixResult("dropped", reason=f"{age:.1f} s old")
        cov, has_yaw, yaw_var, c_py, lever = self._fix_cov(fx)
        if not self.initialized:
            return self._initialize(source, fx, cov, has_yaw, yaw_var, pdr, pdr_dyaw_since,
                                    now_ns, lever)
        self.advance(max(now_ns, self.t_ns or now_ns), imu_fresh)
        shift = self._motion_since(fx.t_ns)
        if shift is None:
            counts["dropped"] += 1
            return FixResult("dropped", reason="older than the motion history")
        z, h, H, R, angles = self._fix_model(source, fx, shift, cov, has_yaw, yaw_var, c_py,
                                             lever, pdr, pdr_dyaw_since, age)
        n = len(z)
        # successive fixes of one source share most of their error (same planes, same
        # tag): R_eff = R max(1, tau / dt), dt = time since that source's last accepted fix
        last = self._last_fix_ns.get(source)
        dt_fix = math.inf if last is None else max((fx.t_ns - last) * 1e-9, 1e-3)
        R = R * max(1.0, c.fix_correlation_time_s / dt_fix)
        # a source that under-reports its covariance is found out by its innovations:
        # R is scaled by a per-source factor that follows the normalised innovation
        # squared (NIS) of its accepted fixes (adaptive R, Mehra 1970), never below 1
        scale = self.fix_scale.setdefault(source, [1.0, 1.0])
        sc = np.ones(n)
        sc[:2] = math.sqrt(scale[0])
        if n == 3:
            sc[2] = math.sqrt(scale[1])
        R = R * np.outer(sc, sc)
        y = _residual(angles)(z, h)
        hph = H @ self.P @ H.T
        S = hph + R
        d2 = float(y @ np.linalg.solve(S, y))
        thr = float(chi2.ppf(self.gates[source], n))
        if not math.isfinite(d2) or d2 > thr:
            counts["rejected"] += 1
            self._note_rejected(source, fx, y, R)
            if self._reacquire(source, fx, cov, has_yaw, yaw_var, lever, pdr, pdr_dyaw_since,
                               now_ns, z[:2]):
                counts["reacquired"] = counts.get("reacquired", 0) + 1
                return FixResult("reacquired", d2, thr)
            return FixResult("rejected", d2, thr, "gate")
        self._rejected.pop(source, None)
        self._last_fix_ns[source] = fx.t_ns
        self.support.add(source)
        self._overturned.discard(source)
        self._adapt(scale, y, S, n)
        # heavy tails: the excess of an accepted fix's normalised innovation over the
        # Huber threshold is put on the fix (R <- alpha R), never on the state
        alpha = self._robust_scale(y, hph, R, float(chi2.ppf(c.fix_robust_prob, n)))
        if alpha > 1.0:
            counts["downweighted"] = counts.get("downweighted", 0) + 1
        if source == LEARNT_BIAS_SOURCE and c.marker_bias_from_data:
            self._learn_bias(fx.t_ns, z, h, H, R, angles)
        self._update(z, h, H, alpha * R, angles)
        if math.isfinite(fx.z_var) and fx.z_var < 1e3:
            self.z_m, self.z_var = fx.z, max(fx.z_var, 1e-4)
        counts["accepted"] += 1
        self._record(self.t_ns or now_ns)
        self._release(self.t_ns or now_ns)
        return FixResult("accepted", d2, thr)

    def _learn_bias(self, t_ns: int, z: FloatArray, h: FloatArray, H: FloatArray,
                    R: FloatArray, angles: tuple[int, ...]) -> None:
        """With `marker_bias_from_data`, each row of an accepted marker fix against the
        filter's prediction without the bias state of that row (x: m_x, y: m_y, yaw: m_yaw)
        feeds a `PersistentOffset` over `marker_bias_time_s`; the state's sigma becomes what
        that shows (the position pair: the RMS of its two; at most the configured sigma),
        and when it grows, the state's variance grows by the same amount. Fixes that agree
        with the other sources keep the bias states near zero and their full weight; fixes
        that stay off by one sign get bias states of that size. A bias nothing else
        observes (marker fixes the only absolute source) is not learnt."""
        tau = self.config.marker_bias_time_s
        if tau <= 0.0:  # not modelled
            return
        pos_b, yaw_b = SOURCE_BIAS[LEARNT_BIAS_SOURCE]
        cfg = {idx[0]: sig for idx, sig, _ in self._gauss_markov_cfg()}
        groups: list[tuple[tuple[int, ...], tuple[int, ...]]] = (
            [((*pos_b,), (0, 1))] if pos_b is not None else [])
        if yaw_b is not None and len(z) == 3:
            groups.append(((yaw_b,), (2,)))
        P = self.P.copy()
        for states, rows in groups:
            cap = cfg[states[0]]
            if cap <= 0.0:
                continue
            var_sum = 0.0
            for i, k in zip(states, rows):
                row = H[k].copy()
                row[list(states)] = 0.0  # the prediction without this row's bias state
                pred = float(h[k] - H[k, i] * self.x[i])
                r = float(z[k] - pred)
                if k in angles:
                    r = float(wrap_angle(r))
                off = self._offsets.setdefault(i, PersistentOffset(tau))
                off.add(t_ns, r, float(R[k, k]), float(row @ self.P @ row))
                var_sum += off.sigma() ** 2
            new = min(cap, math.sqrt(var_sum / len(states)))
            old = self._bias_learnt[states[0]]
            for i in states:
                if new > old:
                    P[i, i] += new * new - old * old
                self._bias_learnt[i] = new
        self.ekf.P = P

    def _fix_cov(self, fx: Fix) -> tuple[FloatArray, bool, float, FloatArray, FloatArray]:
        """(position covariance, has_yaw, yaw variance, cov(position, yaw), lever arm) of a
        fix, floored: the lever arm g = cov(p, yaw) / var(yaw) is how far the position
        moves per radian of the fix's yaw error (a marker fix: the device-to-tag offset
        turned by 90 deg). The cross terms are dropped when the (x, y, yaw) covariance they
        make is not positive semi-definite, or the fix gives no yaw."""
        c = self.config
        cov = np.array(fx.cov_xy, float).reshape(2, 2)
        cov = 0.5 * (cov + cov.T) + np.eye(2) * c.fix_min_sigma_m**2
        yaw_var = fx.yaw_var
        has_yaw = math.isfinite(yaw_var) and yaw_var <= c.fix_max_yaw_sigma_rad**2
        yaw_var = max(yaw_var, c.fix_min_yaw_sigma_rad**2) if has_yaw else math.inf
        c_py = np.zeros(2)
        lever = np.zeros(2)
        if has_yaw and fx.cov_xy_yaw is not None:
            cand = np.asarray(fx.cov_xy_yaw, float).reshape(2)
            full = np.zeros((3, 3))
            full[:2, :2], full[2, 2] = cov, yaw_var
            full[:2, 2] = full[2, :2] = cand
            if np.all(np.isfinite(cand)) and float(np.linalg.eigvalsh(full).min()) >= -1e-12:
                c_py = cand
                lever = cand / max(fx.yaw_var, 1e-12)
        return cov, has_yaw, yaw_var, c_py, lever

    def _fix_model(self, source: str, fx: Fix, shift: FloatArray, cov: FloatArray,
                   has_yaw: bool, yaw_var: float, c_py: FloatArray, lever: FloatArray,
                   pdr: PdrHeading | None, pdr_dyaw_since: float, age: float
                   ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, tuple[int, ...]]:
        """(z, h, H, R, angle rows) of a fix:

            z = [x, y (, yaw)] moved to now by the motion since its stamp
            h = [p + b_s + g m_yaw_s (, yaw_ref + m_yaw_s)]
            R = the fix's (x, y, yaw) covariance with its cross terms (+ the reference's
                yaw noise, + 5 % of the motion it was moved by)

        b_s, m_yaw_s: the source's bias states (SOURCE_BIAS), g its lever arm; yaw_ref is
        yaw_vio + theta (or yaw_pdr + delta without VIO)."""
        c = self.config
        x = self.x
        pos_b, yaw_b = SOURCE_BIAS[source]
        e = np.eye(DIM)
        h_list = [float(x[PX]), float(x[PY])]
        H_rows = [e[PX].copy(), e[PY].copy()]
        yaw_term = (yaw_b is not None and self._bias_sigma(yaw_b) > 0.0
                    and bool(np.any(lever)))
        if yaw_term:  # + (R(-m_yaw) - I) d: the offset d turned back by the yaw bias
            off, jac = _yaw_bias_offset(lever, float(x[yaw_b]))
        for k in range(2):
            if pos_b is not None and self._bias_sigma(pos_b[k]) > 0.0:  # h = p + b
                h_list[k] += float(x[pos_b[k]])
                H_rows[k][pos_b[k]] = 1.0
            if yaw_term:
                h_list[k] += float(off[k])
                H_rows[k][yaw_b] = float(jac[k])
        z_list = [fx.x + float(shift[0]), fx.y + float(shift[1])]
        yaw_row = None
        if has_yaw:
            v = self._vio_at(fx.t_ns) if self.theta_valid else None
            if v is None and self.theta_valid and self.vio_last is not None and age < 0.2:
                v = self.vio_last
            if v is not None:
                yaw_row = (v.yaw + float(x[TH]), TH, math.radians(0.2) ** 2)
            elif self.delta_valid and pdr is not None:
                yaw_row = (pdr.device_yaw - pdr_dyaw_since + float(x[DL]), DL,
                           c.step_heading_sigma_rad**2)
        angles: tuple[int, ...] = ()
        if yaw_row is not None:
            z_list.append(fx.yaw)
            row = np.zeros(DIM)
            row[yaw_row[1]] = 1.0
            hy = yaw_row[0]
            if yaw_b is not None and self._bias_sigma(yaw_b) > 0.0:
                hy += float(x[yaw_b])
                row[yaw_b] = 1.0
            h_list.append(float(wrap_angle(hy)))
            H_rows.append(row)
            angles = (2,)
        n = len(z_list)
        R = np.zeros((n, n))
        R[:2, :2] = cov + np.eye(2) * (0.05 * float(np.hypot(*shift))) ** 2
        if yaw_row is not None:
            R[2, 2] = yaw_var + yaw_row[2]
            R[:2, 2] = R[2, :2] = c_py
        return np.array(z_list), np.array(h_list), np.array(H_rows), R, angles

    def _adapt(self, scale: list[float], y: FloatArray, S: FloatArray, n: int) -> None:
        """The per-source covariance scale follows the NIS of its accepted fixes (an
        exponential average over `fix_adaptive_window` fixes, each NIS capped at 10 per
        degree of freedom; never below 1, at most `fix_max_cov_scale`). Rejected fixes
        never feed it: a scale they raised would widen the gate until the next outlier
        passes."""
        c = self.config
        if c.fix_adaptive_window <= 0:
            return
        a = 1.0 / c.fix_adaptive_window
        nis_xy = float(y[:2] @ np.linalg.solve(S[:2, :2], y[:2])) / 2.0
        if not math.isfinite(nis_xy):
            return
        scale[0] = min(max(scale[0] * (1.0 + a * (min(nis_xy, 10.0) - 1.0)), 1.0),
                       c.fix_max_cov_scale)
        if n == 3:
            nis_yaw = float(y[2] ** 2 / S[2, 2])
            scale[1] = min(max(scale[1] * (1.0 + a * (min(nis_yaw, 10.0) - 1.0)), 1.0),
                           c.fix_max_cov_scale)

    @staticmethod
    def _robust_scale(y: FloatArray, hph: FloatArray, R: FloatArray, k2: float) -> float:
        """Huber weighting on the normalised innovation: alpha >= 1 such that
        y' (H P H' + alpha R)^-1 y = k2 when d^2 exceeds k2 (1 otherwise), found by
        bisection on log(alpha); the fix then counts with weight 1/alpha. d^2 falls
        monotonically in alpha, so the root is unique."""

        def d2(alpha: float) -> float:
            return float(y @ np.linalg.solve(hph + alpha * R, y))

        if not d2(1.0) > k2:
            return 1.0
        lo, hi = 0.0, math.log(1e8)
        if d2(math.exp(hi)) > k2:
            return math.exp(hi)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if d2(math.exp(mid)) > k2:
                lo = mid
            else:
                hi = mid
        return math.exp(hi)

    def _note_rejected(self, source: str, fx: Fix, y: FloatArray, R: FloatArray) -> None:
        """Keep a rejected fix's position innovation, its R, the filter position and what
        VIO saw at its stamp (`_Seen`) for re-acquisition: per source (consecutive ones),
        and across sources (the recent ones, for confirmation by an independent source)."""
        c = self.config
        v = self._vio_at(fx.t_ns)
        if v is None and self.vio_last is not None and abs(fx.t_ns - self.vio_last.t_ns) < 2e8:
            v = self.vio_last
        epoch = self.counts["vio_gaps"] + self.counts["vio_jumps"] + self.counts["vio_resets"]
        has_yaw = math.isfinite(fx.yaw_var) and fx.yaw_var <= c.fix_max_yaw_sigma_rad**2
        th, th_var = math.nan, math.inf
        if v is not None and has_yaw:
            th = float(wrap_angle(fx.yaw - v.yaw))
            th_var = max(fx.yaw_var, c.fix_min_yaw_sigma_rad**2) + math.radians(0.2) ** 2
        seen = _Seen(None if v is None else np.array([v.x, v.y]), epoch, th, th_var)
        rec = (fx, y[:2].copy(), R[:2, :2].copy(), np.array([self.x[PX], self.x[PY]]), seen)
        rej = self._rejected.setdefault(source, [])
        rej.append(rec)
        del rej[:-100]
        self._recent_rejected.append((source, *rec))
        keep_s = max(c.reacquire_quiet_s, c.start_confirm_s)
        while self._recent_rejected and (
                fx.t_ns - self._recent_rejected[0][1].t_ns) * 1e-9 > keep_s:
            self._recent_rejected.popleft()

    def _reacquire(self, source: str, fx: Fix, cov: FloatArray, has_yaw: bool,
                   yaw_var: float, lever: FloatArray, pdr: PdrHeading | None,
                   pdr_dyaw_since: float, now_ns: int, z_now: FloatArray) -> bool:
        """The filter, not the source, is wrong when (all of):

        * `reacquire_after_rejections` or more consecutive rejected fixes of the source
          agree with each other (their innovations within the gate of one another);
        * no other source had a fix accepted in the last `reacquire_quiet_s`;
        * they are confirmed: by an independent source (another source's rejected fix in
          the last `reacquire_quiet_s` whose innovation agrees with theirs, within their
          covariances + `reacquire_confirm_m`), or by VIO-consistent motion (the agreeing
          fixes span `init_baseline_m` of the filter's VIO-carried motion: their
          displacements are VIO's). Several fixes of one source at one place are never
          enough: an equally biased source agrees with itself.

        Then the position restarts from the latest fix (with the source's bias states back
        at their prior, p anti-correlated with them); theta, the VIO-carried heading, is
        kept (a fix's yaw never overrides it here; accepted fixes correct it). Without VIO
        the filter restarts from the fix as at the start, keeping the PDR calibration.

        An unconfirmed hypothesis (one source alone in `support`) is overturned by an
        independent source without the quiet rule (`_overturn`)."""
        c = self.config
        rej = self._rejected.get(source, [])
        if c.reacquire_after_rejections <= 0 or len(rej) < c.reacquire_after_rejections:
            return False
        if (self.theta_valid and len(self.support) == 1 and source not in self.support
                and source not in self._overturned
                and self._overturn(source, fx, cov, yaw_var if has_yaw else math.inf,
                                   lever, z_now)):
            return True
        if any(src != source and (fx.t_ns - t) * 1e-9 < c.reacquire_quiet_s
               for src, t in self._last_fix_ns.items()):
            return False  # another source agrees with the filter: this one is wrong
        thr2 = chi2.ppf(0.999, 2)
        rr = rej[-1][2] + np.eye(2) * 0.1**2
        # the longest run of the latest fixes that agree with each other
        while len(rej) >= c.reacquire_after_rejections:
            ys = np.array([r[1] for r in rej])
            spread = ys - ys.mean(axis=0)
            if max(float(d @ np.linalg.solve(rr, d)) for d in spread) <= thr2:
                break
            rej = rej[1:]
        self._rejected[source] = rej
        if len(rej) < c.reacquire_after_rejections:
            return False
        ybar = np.array([r[1] for r in rej]).mean(axis=0)
        confirmed_by = None
        for src, f2, y2, r2, *_ in self._recent_rejected:
            if src == source or (fx.t_ns - f2.t_ns) * 1e-9 > c.reacquire_quiet_s:
                continue
            dy = y2 - ybar
            s2 = r2 + rej[-1][2] + np.eye(2) * c.reacquire_confirm_m**2
            if float(dy @ np.linalg.solve(s2, dy)) <= thr2:
                confirmed_by = src
                break
        confirmed = confirmed_by is not None
        if not confirmed and self.theta_valid:
            path = max(float(np.hypot(*(r[3] - rej[0][3]))) for r in rej)
            confirmed = path >= c.init_baseline_m
        if not confirmed:
            return False
        if self.theta_valid:
            self._restart_position(source, z_now, cov, lever)
        else:
            keep = self.x.copy(), self.P.copy(), self.delta_valid
            self.initialized = False
            res = self._initialize(source, fx, cov, has_yaw, yaw_var, pdr, pdr_dyaw_since,
                                   now_ns, lever)
            if res.status != "initialized":
                self.ekf.x, self.ekf.P = keep[0], keep[1]
                self.initialized, self.delta_valid = True, keep[2]
                return False
            if keep[2]:
                x, P = self.x.copy(), self.P.copy()
                for i in (BL, MU):
                    x[i], P[i, i] = keep[0][i], keep[1][i, i]
                if not has_yaw:
                    x[DL], P[DL, DL] = keep[0][DL], keep[1][DL, DL] + math.radians(5.0) ** 2
                    self.delta_valid = True
                self.ekf.x, self.ekf.P = x, P
        self._rejected.pop(source, None)
        self._last_fix_ns[source] = fx.t_ns
        self.support = {source} if confirmed_by is None else {source, confirmed_by}
        self.counts["reacquired"] = self.counts.get("reacquired", 0) + 1
        self._record(self.t_ns or now_ns)
        return True

    def _overturn(self, source: str, fx: Fix, cov: FloatArray, yaw_var: float,
                  lever: FloatArray, z_now: FloatArray) -> bool:
        """Overturn an unconfirmed hypothesis (every accepted fix since the last start or
        restart came from one other source, and no fix of `source` was accepted) when the
        latest `reacquire_after_rejections` or more consecutive rejected fixes of `source`
        agree with each other under VIO-carried motion, spanning `init_baseline_m` of it:

            o_i = z_i - R(theta_s) p_odom,i   the same for all (within R_i,
                  `reacquire_confirm_m` and 5 % of the VIO path since the fix),

        theta_s their own theta (yaw_fix - yaw_vio, circular mean) when every fix has a yaw
        and those agree with one another within their variances (so their yaws follow VIO's
        heading changes), else the filter's theta. Two sources that disagree give no reason
        to prefer the one that happened to come first; one whose fixes were never confirmed
        by another source is given up for an independent one that is self-consistent over
        metres of VIO motion. The position restarts from the latest fix; theta becomes
        theta_s when it differs from the filter's beyond their joint 3 sigma (a wrong twin
        turned 180 deg), delta turned with it. The overturned source joins `_overturned`:
        it cannot overturn back (no ping-pong) until a fix of it is accepted again."""
        c = self.config
        rej = self._rejected.get(source, [])
        n_min = c.reacquire_after_rejections
        seen = [r[4] for r in rej]
        k = len(rej)
        # the trailing run with odom positions of the latest VIO epoch
        j = k
        while j > 0 and seen[j - 1].odom is not None and seen[j - 1].epoch == seen[-1].epoch:
            j -= 1
        run = rej[j:]
        if len(run) < n_min:
            return False
        thr2 = float(chi2.ppf(0.999, 2))
        thr1 = float(chi2.ppf(0.999, 1))
        th_f = float(self.x[TH])
        odom_last = run[-1][4].odom
        assert odom_last is not None
        for start in range(0, len(run) - n_min + 1):  # the longest consistent run
            cand = run[start:]
            odoms = np.array([r[4].odom for r in cand])
            path = max(float(np.hypot(*(o - odoms[0]))) for o in odoms)
            if path < c.init_baseline_m:
                return False  # shorter runs span less
            ths = np.array([r[4].theta for r in cand])
            th_vars = np.array([r[4].theta_var for r in cand])
            th_s, own = th_f, False
            if np.all(np.isfinite(ths)):
                m = math.atan2(float(np.mean(np.sin(ths))), float(np.mean(np.cos(ths))))
                dev = np.array([float(wrap_angle(t - m)) for t in ths])
                if np.all(dev**2 <= thr1 * (th_vars + math.radians(1.0) ** 2)):
                    th_s, own = m, True
            rot = _rot(th_s)
            zs = np.array([[r[0].x, r[0].y] for r in cand])
            orig = zs - odoms @ rot.T
            o_bar = orig.mean(axis=0)
            ok = True
            for r, o, od in zip(cand, orig, odoms):
                slack = c.reacquire_confirm_m**2 + (0.05 * float(np.hypot(*(od - odom_last)))) ** 2
                s2 = np.array(r[0].cov_xy, float).reshape(2, 2) + np.eye(2) * (
                    c.fix_min_sigma_m**2 + slack)
                d = o - o_bar
                if float(d @ np.linalg.solve(s2, d)) > thr2:
                    ok = False
                    break
            if ok:
                break
        else:
            return False
        old = set(self.support)
        yaw_states: tuple[int, ...] = ()
        if own:
            var_s = float(np.mean(th_vars))
            dth = float(wrap_angle(th_s - th_f))
            if dth * dth > 9.0 * (var_s + float(self.P[TH, TH])):
                x, P = self.x.copy(), self.P.copy()
                x[TH] = th_s
                P[TH, :] = P[:, TH] = 0.0
                P[TH, TH] = var_s
                yaw_states = (TH,)
                if self.delta_valid:  # delta = theta + yaw_vio - yaw_pdr turns with theta
                    x[DL] = wrap_angle(float(x[DL]) + dth)
                    P[DL, :] = P[:, DL] = 0.0
                    P[DL, DL] = var_s + c.step_heading_sigma_rad**2
                    P[TH, DL] = P[DL, TH] = var_s
                    yaw_states = (TH, DL)
                self.ekf.x, self.ekf.P = x, P
                # the latest fix moved to now by the motion since, in the new frame
                z_now = np.array([fx.x, fx.y]) + _rot(th_s) @ (
                    (self.vio_last.x - odom_last[0], self.vio_last.y - odom_last[1])
                    if self.vio_last is not None else np.zeros(2))
        self._restart_position(source, z_now, cov, lever, yaw_states)
        for src in old:  # their bias states were learnt against the wrong hypothesis
            for i in self._bias_indices(src):
                x, P = self.x.copy(), self.P.copy()
                x[i] = 0.0
                P[i, :] = P[:, i] = 0.0
                P[i, i] = self._bias_sigma(i) ** 2
                self.ekf.x, self.ekf.P = x, P
            for i in _source_bias_states(src):  # shown against the wrong hypothesis too
                self._offsets.pop(i, None)
            self._rejected.pop(src, None)
        self._overturned |= old
        self._rejected.pop(source, None)
        self._last_fix_ns[source] = fx.t_ns
        self.support = {source}
        self.counts["overturned"] = self.counts.get("overturned", 0) + 1
        self._record(self.t_ns or fx.t_ns)
        return True

    def _restart_position(self, source: str, z: FloatArray, cov: FloatArray,
                          lever: FloatArray, yaw_states: tuple[int, ...] = ()) -> None:
        """p <- z - (the source's bias terms), the source's bias states back at their prior
        (0, steady-state variance), p uncorrelated with the rest (but with `yaw_states`,
        set from the same source's yaw); everything else kept."""
        x, P = self.x.copy(), self.P.copy()
        idx = [PX, PY, *self._bias_indices(source)]
        for i in idx:
            P[i, :] = 0.0
            P[:, i] = 0.0
            x[i] = 0.0
        x[PX], x[PY] = float(z[0]), float(z[1])
        P[:2, :2] = cov
        for i in self._bias_indices(source):
            P[i, i] = self._bias_sigma(i) ** 2
        self._couple_bias(P, self._bias_rows(source, lever, yaw_states))
        self.ekf.x, self.ekf.P = x, 0.5 * (P + P.T)

    def _bias_indices(self, source: str) -> list[int]:
        return [i for i in _source_bias_states(source) if self._bias_sigma(i) > 0.0]

    def _bias_rows(self, source: str, lever: FloatArray, yaw_states: tuple[int, ...]
                   ) -> FloatArray:
        """D with state = (fix value) + D b for a state taken from a fix of `source`: the
        position rows -1 on b_s and -g on m_yaw_s, the yaw rows (`yaw_states`: theta and/or
        delta set from the fix's yaw) -1 on m_yaw_s."""
        D = np.zeros((DIM, DIM))
        pos_b, yaw_b = SOURCE_BIAS[source]
        for k, i in enumerate((PX, PY)):
            if pos_b is not None and self._bias_sigma(pos_b[k]) > 0.0:
                D[i, pos_b[k]] = -1.0
            if yaw_b is not None and self._bias_sigma(yaw_b) > 0.0:
                D[i, yaw_b] = -float(lever[k])
        if yaw_b is not None and self._bias_sigma(yaw_b) > 0.0:
            for i in yaw_states:
                D[i, yaw_b] = -1.0
        return D

    def _couple_bias(self, P: FloatArray, D: FloatArray) -> None:
        """A state x = z + D b taken from a fix whose bias states b have the covariance Sb
        (diagonal, in P): cov(x) = R + D Sb D', cov(x, b) = D Sb (in place)."""
        sb = np.zeros((DIM, DIM))
        for i in SOURCE_BIAS_STATES:
            sb[i, i] = P[i, i]
        ds = D @ sb
        P += ds @ D.T + ds + ds.T

    def _initialize(self, source: str, fx: Fix, cov: FloatArray, has_yaw: bool, yaw_var: float,
                    pdr: PdrHeading | None, pdr_dyaw_since: float, now_ns: int,
                    lever: FloatArray | None = None) -> FixResult:
        """The first accepted fix: position from it; theta/delta from its yaw, or from the
        PDR heading (magnetometer + declination prior), or from a second fix. What is taken
        from the fix carries the source's bias states' uncertainty (`_couple_bias`), and
        position and yaw taken from it keep the fix's cross-covariance."""
        lever = np.zeros(2) if lever is None else lever
        c_py = lever * fx.yaw_var if has_yaw and math.isfinite(fx.yaw_var) else np.zeros(2)
        yaw_states: list[int] = []
        c = self.config
        v = self._vio_at(fx.t_ns) or (self.vio_last if self.vio_last is not None and
                                      abs(now_ns - self.vio_last.t_ns) < 0.5e9 else None)
        pdr_yaw = None if pdr is None else float(wrap_angle(pdr.device_yaw - pdr_dyaw_since))
        x = np.zeros(DIM)
        P = np.zeros((DIM, DIM))
        x[PX], x[PY] = fx.x, fx.y
        P[:2, :2] = cov
        P[BL, BL] = c.length_bias_sigma0_m**2
        P[MU, MU] = c.mount_sigma0_rad**2
        self._init_bias(P)
        theta_ok = delta_ok = False
        if has_yaw:
            if v is not None:
                x[TH], P[TH, TH], theta_ok = wrap_angle(fx.yaw - v.yaw), yaw_var, True
                yaw_states.append(TH)
            if pdr_yaw is not None:
                x[DL] = wrap_angle(fx.yaw - pdr_yaw)
                P[DL, DL] = yaw_var + c.step_heading_sigma_rad**2
                delta_ok = True
                yaw_states.append(DL)
                if theta_ok:
                    P[TH, DL] = P[DL, TH] = yaw_var
            for j in yaw_states:
                P[:2, j] = P[j, :2] = c_py
        elif pdr is not None and pdr.referenced and pdr_yaw is not None:
            # delta prior: map y is true north, pdr_odom y magnetic north
            x[DL] = -c.magnetic_declination_rad
            P[DL, DL] = c.heading_offset_sigma0_rad**2 + pdr.var
            delta_ok = True
            if v is not None:
                x[TH] = wrap_angle(pdr_yaw + x[DL] - v.yaw)
                P[TH, TH] = P[DL, DL] + c.step_heading_sigma_rad**2
                P[TH, DL] = P[DL, TH] = P[DL, DL]
                theta_ok = True
        if not theta_ok and not delta_ok:
            return self._two_fix_init(source, fx, cov, v, pdr, now_ns)
        P[DL, DL] = P[DL, DL] if delta_ok else 1.0
        P[TH, TH] = P[TH, TH] if theta_ok else 1.0
        self._couple_bias(P, self._bias_rows(source, lever, tuple(yaw_states)))
        self.ekf.x, self.ekf.P = x, P
        self.initialized = True
        self.theta_valid, self.delta_valid = theta_ok, delta_ok
        self.t_ns = max(now_ns, fx.t_ns)
        self.init_ns = self.t_ns
        self.released = False
        if math.isfinite(fx.z_var) and fx.z_var < 1e3:
            self.z_m, self.z_var = fx.z, max(fx.z_var, 1e-4)
        self.applied_since_ns = None
        self.pos_hist.clear()
        self._record(self.t_ns)
        self.pending = None
        self._last_fix_ns[source] = fx.t_ns
        self.support = {source}
        self._release(self.t_ns)
        return FixResult("initialized")

    def _init_bias(self, P: FloatArray) -> None:
        """b, v and m start at 0 with their steady-state variances (in place); a state taken
        from a fix then gets their share through `_couple_bias`."""
        for idx, sigma, _ in self._gauss_markov():
            for i in idx:
                P[i, i] = sigma**2

    def _two_fix_init(self, source: str, fx: Fix, cov: FloatArray, v: VioPose | None,
                      pdr: PdrHeading | None, now_ns: int) -> FixResult:
        """No yaw anywhere: wait for a second fix `init_baseline_m` away; the direction
        between the two fixes against the same displacement in odom gives theta."""
        c = self.config
        if v is None:
            return FixResult("dropped", reason="no yaw and no VIO to initialise from")
        if self.pending is None:
            self.pending = (fx, v.x, v.y, "vio")
            return FixResult("dropped", reason="waiting for a second fix")
        f0, ox, oy, _ = self.pending
        dm = np.array([fx.x - f0.x, fx.y - f0.y])
        do = np.array([v.x - ox, v.y - oy])
        if float(np.hypot(*dm)) < c.init_baseline_m or float(np.hypot(*do)) < c.init_baseline_m:
            return FixResult("dropped", reason="waiting for a fix further away")
        theta = math.atan2(dm[1], dm[0]) - math.atan2(do[1], do[0])
        sig = math.sqrt(float(np.trace(cov)) + float(np.trace(f0.cov_xy))) / float(np.hypot(*dm))
        x = np.zeros(DIM)
        P = np.eye(DIM)
        x[PX], x[PY], x[TH] = fx.x, fx.y, wrap_angle(theta)
        P[:2, :2] = cov
        P[TH, TH] = sig**2 + (0.02 * float(np.hypot(*do)) / float(np.hypot(*dm))) ** 2
        P[BL, BL] = c.length_bias_sigma0_m**2
        P[MU, MU] = c.mount_sigma0_rad**2
        for idx, _, _ in self._gauss_markov_table():
            P[idx, :] = 0.0
            P[:, idx] = 0.0
        self._init_bias(P)
        self._couple_bias(P, self._bias_rows(source, np.zeros(2), ()))
        self.ekf.x, self.ekf.P = x, P
        self.initialized, self.theta_valid, self.delta_valid = True, True, False
        self.t_ns = max(now_ns, fx.t_ns)
        self.init_ns = self.t_ns
        self.released = False
        self.applied_since_ns = None
        self.pos_hist.clear()
        self._record(self.t_ns)
        self.pending = None
        self.support = {source}
        self._release(self.t_ns)
        return FixResult("initialized")

    # ================================================================== outputs
    def pose(self, vio: VioPose | None, pdr: PdrHeading | None,
             vio_yaw_var: float) -> tuple[float, float, float, FloatArray] | None:
        """(x, y, yaw, 3x3 covariance of x, y, yaw) in map, or None before the first fix
        or when no yaw source is valid; with VIO, the position at `vio` (`preview`: a pose
        published at its arrival, before the filter has applied it)."""
        if not self.initialized or not self.released:
            return None
        x, P = self.x, self.P
        if vio is not None and self.theta_valid:
            yaw = float(wrap_angle(vio.yaw + float(x[TH])))
            j, extra = TH, vio_yaw_var
        elif pdr is not None and self.delta_valid:
            yaw = float(wrap_angle(pdr.device_yaw + float(x[DL])))
            j, extra = DL, self.config.step_heading_sigma_rad**2
        else:
            return None
        idx = [PX, PY, j]
        cov = P[np.ix_(idx, idx)].copy()
        cov[2, 2] += extra
        ahead = self.preview(vio) if vio is not None and j == TH else None
        px, py = ahead if ahead is not None else (float(x[PX]), float(x[PY]))
        return px, py, yaw, cov

    def preview(self, pose: VioPose) -> tuple[float, float] | None:
        """The position at a VIO pose not yet applied, as `vio()` will move it (1) without
        its noise: p + R(theta) d_odom + v |d_odom| from the last applied pose; the position
        itself at that pose; None when the pose would not be applied as a delta (a gap, a
        jump, no VIO-driven filter)."""
        prev = self.vio_last
        if not self.initialized or not self.theta_valid or prev is None:
            return None
        x = self.x
        dt = (pose.t_ns - prev.t_ns) * 1e-9
        if dt == 0.0:
            return float(x[PX]), float(x[PY])
        c = self.config
        d = np.array([pose.x - prev.x, pose.y - prev.y])
        dist = float(np.hypot(d[0], d[1]))
        if dt < 0.0 or dt > c.vio_timeout_s or self._jumped(
                dt, dist, float(wrap_angle(pose.yaw - prev.yaw))):
            return None
        rd = _rot(float(x[TH])) @ d
        # v as `advance` will have decayed it to the pose's time
        ahead_s = 0.0 if self.t_ns is None else max((pose.t_ns - self.t_ns) * 1e-9, 0.0)
        phi = math.exp(-ahead_s / c.vio_drift_time_s) if c.vio_drift_time_s > 0.0 else 1.0
        return (float(x[PX] + rd[0] + phi * x[VX] * dist),
                float(x[PY] + rd[1] + phi * x[VY] * dist))

    def map_to_odom(self, pose: VioPose | None = None) -> tuple[float, float, float] | None:
        """(t_x, t_y, theta) of map -> odom: p_map = R(theta) p_odom + t; at the last
        applied VIO pose, or at `pose` (not yet applied, see `preview`) when given."""
        if (not self.initialized or not self.released or not self.theta_valid
                or self.vio_last is None):
            return None
        th = float(self.x[TH])
        v = self.vio_last
        p = (float(self.x[PX]), float(self.x[PY]))
        if pose is not None:
            ahead = self.preview(pose)
            if ahead is not None:
                v, p = pose, ahead
        r = _rot(th) @ np.array([v.x, v.y])
        return float(p[0] - r[0]), float(p[1] - r[1]), th
