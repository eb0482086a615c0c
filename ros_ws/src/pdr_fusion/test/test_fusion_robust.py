"""Robustness of the fusion filter to a biased, over-confident source (issue 13): on a
seeded synthetic walk with VIO, unbiased tight plane-like fixes and marker-like fixes whose
heading is 8-15 deg off for minutes (a gyro-bias-carried tag heading: each fix placed
0.5-1 m sideways, its reported covariance 3-4x too small), the fused position stays with
the unbiased source; and one fix update checked against a hand computation."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from indoorloc_core import msgs
from indoorloc_core.geometry import quat_from_yaw, wrap_angle
from pdr_fusion.adapters import fix_from_msg
from pdr_fusion.fusion import TH, WT, FusionConfig, FusionFilter, VioPose

S = 1_000_000_000


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


@dataclass
class Walk:
    t: np.ndarray  # s
    p: np.ndarray  # (N, 2) true position in map
    yaw: np.ndarray  # true yaw in map


def walk(seed: int, duration_s: float = 150.0, dt: float = 0.1) -> Walk:
    """Straight legs of 4-10 m at 1-1.3 m/s joined by turns of 60-120 deg at 60 deg/s."""
    rng = np.random.default_rng(seed)
    t, p, yaw = [0.0], [np.zeros(2)], [0.3]
    while t[-1] < duration_s:
        speed = rng.uniform(1.0, 1.3)
        for _ in range(int(rng.uniform(4.0, 10.0) / (speed * dt))):
            p.append(p[-1] + speed * dt * np.array([math.cos(yaw[-1]), math.sin(yaw[-1])]))
            yaw.append(yaw[-1])
            t.append(t[-1] + dt)
        turn = math.radians(rng.uniform(60.0, 120.0)) * rng.choice([-1.0, 1.0])
        for _ in range(int(abs(turn) / math.radians(60.0) / dt)):
            p.append(p[-1] + 0.3 * dt * np.array([math.cos(yaw[-1]), math.sin(yaw[-1])]))
            yaw.append(yaw[-1] + math.copysign(math.radians(60.0) * dt, turn))
            t.append(t[-1] + dt)
    return Walk(np.array(t), np.array(p), np.array(yaw))


def fix_msg(t_ns: int, xy: np.ndarray, yaw: float, cov3: np.ndarray) -> object:
    """A PoseWithCovarianceStamped with the (x, y, yaw) covariance cov3 (cross terms too)."""
    c6 = np.diag([0.0, 0.0, 0.1**2, 1e6, 1e6, 0.0])
    idx = [0, 1, 5]
    c6[np.ix_(idx, idx)] = cov3
    return msgs.pose_with_covariance_stamped(t_ns, "map", (float(xy[0]), float(xy[1]), 0.0),
                                             quat_from_yaw(yaw), c6)


def run(seed: int, markers: bool, cfg: FusionConfig | None = None) -> np.ndarray:
    """Position errors (m) of the filter at every VIO pose after the first 10 s."""
    return run_filter(seed, markers, cfg)[0]


def run_filter(seed: int, markers: bool, cfg: FusionConfig | None = None,
               biased: bool = True) -> tuple[np.ndarray, FusionFilter]:
    """`run`'s errors and its filter at the end (`biased` False: the marker-like fixes'
    heading error is 0)."""
    w = walk(seed)
    rng = np.random.default_rng(100 + seed)
    f = FusionFilter(cfg or FusionConfig())
    theta0 = 0.7  # odom is rotated and shifted against map
    r0 = _rot(-theta0)
    odom = np.zeros(2)
    heading_err = math.radians(rng.uniform(8.0, 15.0)) if biased else 0.0
    errs = []
    for k, t_s in enumerate(w.t):
        t_ns = int(round(t_s * 1e9))
        if k:  # VIO: the true displacement, 1 % short, with noise, in the odom frame
            d = w.p[k] - w.p[k - 1]
            odom = odom + r0 @ (0.99 * d + rng.normal(0.0, 0.003, 2))
        f.vio(VioPose(t_ns, float(odom[0]), float(odom[1]), 0.0,
                      float(w.yaw[k] - theta0), float(w.yaw[k] - theta0), 0.01), None, False)
        if k % 5 == 0:  # plane-like fixes at 2 Hz: unbiased, honest, tight
            s, sy = 0.05, math.radians(0.5)
            z = w.p[k] + rng.normal(0.0, s, 2)
            m = fix_msg(t_ns, z, float(w.yaw[k] + rng.normal(0.0, sy)),
                        np.diag([s * s, s * s, sy * sy]))
            fx, _ = fix_from_msg(t_ns, m)
            assert fx is not None
            f.fix("plane_matcher", fx, None, 0.0, t_ns, False)
        # marker-like fixes at 5 Hz, 10 s of every 20 s: a tag 2.5-4.5 m ahead, the device
        # placed with a heading 8-15 deg off (slowly varying), reporting a 4 deg sigma
        if markers and k % 2 == 0 and (t_s % 20.0) >= 10.0:
            u = np.array([math.cos(w.yaw[k]), math.sin(w.yaw[k])])
            dist = 2.5 + 2.0 * (0.5 + 0.5 * math.sin(0.3 * t_s))
            tag = w.p[k] + dist * (_rot(0.3 * math.sin(0.1 * t_s)) @ u)
            eps = heading_err * (1.0 + 0.2 * math.sin(t_s / 15.0))
            d = tag - w.p[k]
            z = tag - _rot(eps) @ d + rng.normal(0.0, 0.03, 2)
            sy, si = math.radians(4.0), 0.05
            dm = _rot(eps) @ d  # the device-to-tag offset as the locator measured it
            jac = np.array([dm[1], -dm[0]])  # d z / d eps at the locator's own estimate
            cov3 = np.zeros((3, 3))
            cov3[:2, :2] = si * si * np.eye(2) + np.outer(jac, jac) * sy * sy
            cov3[:2, 2] = cov3[2, :2] = jac * sy * sy
            cov3[2, 2] = sy * sy
            m = fix_msg(t_ns, z, float(w.yaw[k] + eps + rng.normal(0.0, math.radians(1.0))),
                        cov3)
            fx, _ = fix_from_msg(t_ns, m)
            assert fx is not None
            f.fix("marker_locator", fx, None, 0.0, t_ns, False)
        if t_s >= 10.0 and f.initialized:
            errs.append(float(np.hypot(*(f.x[:2] - w.p[k]))))
    return np.array(errs), f


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_biased_overconfident_source_cannot_pull_from_an_unbiased_one(seed: int) -> None:
    """The fused error with the biased marker fixes stays within 5 cm (RMSE) and 10 cm
    (max) of the fused error with the plane fixes alone, a tenth of the markers' own
    0.5-1 m (the filter of the base commit: 0.23-0.29 m RMSE, max 0.55-0.68 m, against
    0.04 m and 0.10 m alone)."""
    alone = run(seed, markers=False)
    both = run(seed, markers=True)

    def rmse(e: np.ndarray) -> float:
        return float(np.sqrt(np.mean(e * e)))

    assert rmse(both) <= rmse(alone) + 0.05, (rmse(both), rmse(alone))
    assert both.max() <= alone.max() + 0.10, (both.max(), alone.max())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_marker_bias_sigmas_are_learnt_from_the_fixes(seed: int) -> None:
    """`marker_bias_from_data`: on the same walk, marker fixes whose heading is 8-15 deg off
    give m_yaw a sigma of that size (at most the configured 10 deg), and m_yaw learns the
    offset; unbiased ones leave it below 1 deg, so their yaws keep their weight (with the
    configured sigmas, the state would stay at 10 deg either way)."""
    from pdr_fusion.fusion import MT

    learn = FusionConfig(marker_bias_from_data=True)
    biased = run_filter(seed, markers=True, cfg=learn)[1]
    assert math.radians(6.0) <= biased._bias_learnt[MT] <= math.radians(10.0)
    assert biased._bias_sigma(MT) == biased._bias_learnt[MT]
    assert math.radians(6.0) <= biased.x[MT] <= math.radians(18.0)
    honest = run_filter(seed, markers=True, cfg=learn, biased=False)[1]
    assert honest._bias_learnt[MT] < math.radians(1.0)
    fixed = run_filter(seed, markers=True, cfg=FusionConfig(marker_bias_from_data=False),
                       biased=False)[1]
    assert fixed._bias_sigma(MT) == pytest.approx(math.radians(10.0))


def test_persistent_offset_against_a_hand_computation() -> None:
    """Three residuals 1 s and 2 s apart over tau = 2 s: weights e^(-3/2), e^(-2/2), 1;
    sigma^2 = r_bar^2 - sum(w^2 var) / sum(w)^2 - sum(w ref_var) / sum(w)."""
    from pdr_fusion.fusion import PersistentOffset

    off = PersistentOffset(2.0)
    assert off.sigma() == 0.0
    data = [(0, 0.30, 0.01, 0.002), (1 * S, 0.20, 0.02, 0.001), (3 * S, 0.25, 0.01, 0.003)]
    for t, r, v, q in data:
        off.add(t, r, v, q)
    w = np.exp(-np.array([3.0, 2.0, 0.0]) / 2.0)
    r, v, q = (np.array([d[i] for d in data]) for i in (1, 2, 3))
    mean = float(w @ r / w.sum())
    want = mean**2 - float(w**2 @ v) / w.sum() ** 2 - float(w @ q) / w.sum()
    assert off.sigma() == pytest.approx(math.sqrt(want), rel=1e-12)
    noisy = PersistentOffset(2.0)
    noisy.add(0, 0.1, 0.04, 0.0)  # a residual its own noise explains
    assert noisy.sigma() == 0.0


@pytest.mark.parametrize("eps_deg", [-20.0, 3.0, 15.0])
def test_the_yaw_bias_offset_is_the_exact_rotation(eps_deg: float) -> None:
    """A fix placed from a tag through a heading eps too far lies at p + (I - R(eps)) d
    (d: the true device-to-tag offset); `_yaw_bias_offset` of its lever arm (from the
    offset the fix saw, R(eps) d) at m = eps gives exactly that offset, and its derivative
    is the lever arm at m = 0 and the numerical derivative elsewhere."""
    from pdr_fusion.fusion import _yaw_bias_offset

    eps = math.radians(eps_deg)
    d = np.array([3.0, -1.5])
    dm = _rot(eps) @ d
    g = np.array([dm[1], -dm[0]])
    off, _ = _yaw_bias_offset(g, eps)
    assert np.allclose(off, d - dm, atol=1e-12)
    assert np.allclose(_yaw_bias_offset(g, 0.0)[0], 0.0)
    assert np.allclose(_yaw_bias_offset(g, 0.0)[1], g)
    h = 1e-6
    num = (_yaw_bias_offset(g, eps + h)[0] - _yaw_bias_offset(g, eps - h)[0]) / (2 * h)
    assert np.allclose(_yaw_bias_offset(g, eps)[1], num, atol=1e-6)


# ------------------------------------------------------------------ re-acquisition
def _still_filter(cfg: FusionConfig | None = None) -> tuple[FusionFilter, Any, Any]:
    """A filter started at (0, 0) with yaw 0 from a relocalization fix, the device still
    (VIO at the origin); `vio(t)` and `fix(source, t, x, yaw)` helpers."""
    f = FusionFilter(cfg or FusionConfig())

    def vio(t_s: float) -> None:
        f.vio(VioPose(int(t_s * S), 0.0, 0.0, 0.0, 0.0, 0.0, 0.01), None, False)

    def fix(source: str, t_s: float, x: float, yaw: float = 0.0) -> str:
        m = fix_msg(int(t_s * S), np.array([x, 0.0]), yaw,
                    np.diag([0.05**2, 0.05**2, math.radians(1.0) ** 2]))
        fx, _ = fix_from_msg(int(t_s * S), m)
        assert fx is not None
        return f.fix(source, fx, None, 0.0, int(t_s * S), False).status

    vio(0.0)
    assert fix("relocalization", 0.0, 0.0) == "initialized"
    return f, vio, fix


def test_agreeing_fixes_of_one_source_alone_never_restart_the_filter() -> None:
    """Twenty mutually agreeing plane fixes 5 m away (an equally biased source agrees with
    itself), the device still: no restart; one agreeing fix of an independent source
    confirms them and the next one restarts the position."""
    f, vio, fix = _still_filter()
    t = 20.0
    statuses = []
    for _ in range(20):
        vio(t)
        statuses.append(fix("plane_matcher", t, 5.0))
        t += 0.5
    assert set(statuses) == {"rejected"}, statuses
    assert f.x[0] == pytest.approx(0.0, abs=0.05)
    vio(t)
    assert fix("relocalization", t, 5.0) == "rejected"
    t += 0.5
    vio(t)
    assert fix("plane_matcher", t, 5.0) == "reacquired"
    assert f.x[0] == pytest.approx(5.0)


def test_a_restart_keeps_the_vio_carried_heading() -> None:
    """Confirmed restarting fixes whose yaw contradicts the VIO-carried heading by 40 deg
    move the position, never the heading."""
    f, vio, fix = _still_filter()
    theta = float(f.x[2])
    t = 20.0
    for _ in range(6):
        vio(t)
        fix("plane_matcher", t, 5.0, math.radians(40.0))
        t += 0.5
    vio(t)
    fix("relocalization", t, 5.0, math.radians(40.0))
    t += 0.5
    vio(t)
    assert fix("plane_matcher", t, 5.0, math.radians(40.0)) == "reacquired"
    assert f.x[0] == pytest.approx(5.0)
    assert float(f.x[2]) == pytest.approx(theta, abs=math.radians(0.5))


def test_rejected_fixes_do_not_raise_the_adaptive_scale() -> None:
    """Outliers the gate rejects leave the source's covariance scale where it was (a scale
    they raised would widen the gate until the next outlier passes). No re-acquisition
    here, so that the outliers stay outliers."""
    f, vio, fix = _still_filter(FusionConfig(reacquire_after_rejections=0))
    t = 1.0
    for _ in range(30):
        vio(t)
        assert fix("marker_locator", t, 3.0) == "rejected"
        t += 0.5
    assert f.fix_scale["marker_locator"] == [1.0, 1.0]


# ------------------------------------------------------------------ one update by hand
def test_one_marker_fix_update_against_a_hand_computation() -> None:
    """One marker fix with its (x, y, yaw) cross-covariance on a filter in a known state:
    x and P after the update equal the (extended) Kalman update computed here by hand, with
    h = [p + m + (R(-m_yaw) - I) d, yaw_vio + theta + m_yaw], d = (-g_y, g_x) the
    device-to-tag offset the fix was placed with, g = cov(p, yaw) / var(yaw) (the bias
    states' sigmas as configured: `marker_bias_from_data` off)."""
    from pdr_fusion.fusion import DIM, MT, MX, MY, PX, PY, TH

    cfg = FusionConfig(fix_correlation_time_s=0.0, fix_robust_prob=1.0,
                       fix_min_sigma_m=0.0, fix_min_yaw_sigma_rad=0.0,
                       marker_bias_from_data=False)
    f = FusionFilter(cfg)
    f.vio(VioPose(0, 0.0, 0.0, 0.0, 0.1, 0.1, 0.01), None, False)
    m0 = fix_msg(0, np.array([1.0, 2.0]), 0.4, np.diag([0.1**2, 0.1**2, 0.05**2]))
    fx0, _ = fix_from_msg(0, m0)
    assert fx0 is not None
    assert f.fix("relocalization", fx0, None, 0.0, 0, False).status == "initialized"
    rng = np.random.default_rng(3)
    a = rng.normal(size=(DIM, DIM)) * 0.05
    f.ekf.P = a @ a.T + np.eye(DIM) * 0.01  # a full, known covariance
    f.ekf.x = f.x + rng.normal(size=DIM) * 0.05
    x0, p0 = f.x.copy(), f.P.copy()
    jac, sy = np.array([1.5, -2.0]), 0.08
    cov3 = np.zeros((3, 3))
    cov3[:2, :2] = 0.04**2 * np.eye(2) + np.outer(jac, jac) * sy * sy
    cov3[:2, 2] = cov3[2, :2] = jac * sy * sy
    cov3[2, 2] = sy * sy
    z = np.array([1.2, 1.9, 0.45])
    m = fix_msg(0, z[:2], float(z[2]), cov3)
    fx, _ = fix_from_msg(0, m)
    assert fx is not None
    assert f.fix("marker_locator", fx, None, 0.0, 0, False).status == "accepted"
    # by hand
    g = cov3[:2, 2] / cov3[2, 2]
    d = np.array([-g[1], g[0]])
    c, s = math.cos(x0[MT]), math.sin(x0[MT])
    rd = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])  # R(-m_yaw) d
    H = np.zeros((3, DIM))
    H[0, PX] = H[0, MX] = 1.0
    H[1, PY] = H[1, MY] = 1.0
    H[0, MT], H[1, MT] = rd[1], -rd[0]  # d/dm_yaw of R(-m_yaw) d
    H[2, TH] = H[2, MT] = 1.0
    h = np.array([x0[PX] + x0[MX] + rd[0] - d[0], x0[PY] + x0[MY] + rd[1] - d[1],
                  0.1 + x0[TH] + x0[MT]])
    R = cov3.copy()
    R[2, 2] += math.radians(0.2) ** 2  # the VIO yaw reference's own noise
    y = z - h
    y[2] = (y[2] + math.pi) % (2 * math.pi) - math.pi
    K = p0 @ H.T @ np.linalg.inv(H @ p0 @ H.T + R)
    x1 = x0 + K @ y
    p1 = (np.eye(DIM) - K @ H) @ p0
    assert np.allclose(f.x, x1, atol=1e-9)
    assert np.allclose(f.P, p1, atol=1e-9)


# ------------------------------------------------------------------ start and overturn
Wrong = Callable[[float, np.ndarray, float], tuple[np.ndarray, float]]


def _right(_t: float, p: np.ndarray, yaw: float) -> tuple[np.ndarray, float]:
    return p, yaw


def run_two(seed: int, plane: Wrong, marker: Wrong, plane_from_s: float,
            marker_from_s: float, duration_s: float = 90.0
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, FusionFilter]:
    """A walk with VIO, plane-like fixes (2 Hz, sigma 5 cm, 0.5 deg) from `plane_from_s`
    and marker-like fixes (5 Hz, sigma 10 cm, 2 deg) from `marker_from_s`, both with
    honest covariances, each placed by its `Wrong` (true position, yaw -> reported):
    (times, position errors, yaw errors) of the filter at every VIO pose once it is
    initialised, and the filter."""
    w = walk(seed, duration_s)
    rng = np.random.default_rng(200 + seed)
    f = FusionFilter(FusionConfig())
    theta0 = -1.1
    r0 = _rot(-theta0)
    odom = np.array([3.0, -2.0])
    ts, errs, yerrs = [], [], []
    for k, t_s in enumerate(w.t):
        t_ns = int(round(t_s * 1e9))
        if k:
            odom = odom + r0 @ (w.p[k] - w.p[k - 1] + rng.normal(0.0, 0.003, 2))
        f.vio(VioPose(t_ns, float(odom[0]), float(odom[1]), 0.0,
                      float(w.yaw[k] - theta0), float(w.yaw[k] - theta0), 0.01), None, False)
        for src, wrong, every, s, sy, t0 in (
                ("plane_matcher", plane, 5, 0.05, math.radians(0.5), plane_from_s),
                ("marker_locator", marker, 2, 0.10, math.radians(2.0), marker_from_s)):
            if k % every or t_s < t0:
                continue
            p, yaw = wrong(t_s, w.p[k], float(w.yaw[k]))
            m = fix_msg(t_ns, p + rng.normal(0.0, s, 2), yaw + float(rng.normal(0.0, sy)),
                        np.diag([s * s, s * s, sy * sy]))
            fx, _ = fix_from_msg(t_ns, m)
            assert fx is not None
            f.fix(src, fx, None, 0.0, t_ns, False)
        if f.initialized:
            ts.append(t_s)
            errs.append(float(np.hypot(*(f.x[:2] - w.p[k]))))
            yerrs.append(abs(float(np.angle(np.exp(1j * (w.yaw[k] - theta0 + f.x[2]
                                                         - w.yaw[k]))))))
    return np.array(ts), np.array(errs), np.array(yerrs), f


def _shifted(dx: float, dy: float, until_s: float = math.inf) -> Wrong:
    """A lock `(dx, dy)` off (a wrong match that follows the motion) until `until_s`."""
    def wrong(t: float, p: np.ndarray, yaw: float) -> tuple[np.ndarray, float]:
        return (p + np.array([dx, dy]), yaw) if t < until_s else (p, yaw)
    return wrong


def _twin(c: np.ndarray) -> Wrong:
    """The twin of a building symmetric under a 180 deg turn about c."""
    def wrong(_t: float, p: np.ndarray, yaw: float) -> tuple[np.ndarray, float]:
        return 2.0 * c - p, yaw + math.pi
    return wrong


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_wrong_first_source_is_overturned_by_a_consistent_independent_one(seed: int
                                                                             ) -> None:
    """The plane matcher locks 14 m off from the first second (its fixes follow the motion
    and agree with each other) and the filter starts on it; the marker fixes, right, start
    2 s later. The hypothesis rests on one source alone, so the markers, consistent with one
    another over 3 m of VIO motion, overturn it: the fused error is below 0.3 m within 8 s of
    the first marker fix (40 fixes) and stays there; the planes, right again after 40 s, are
    accepted (the filter of the base commit: 14 m off until the planes come right). A single
    source's equally biased fixes then do not pull it: markers 4 m off from 60 s on, against
    the planes that agree with the state, are rejected and the error stays below 0.3 m."""
    def marker(t: float, p: np.ndarray, yaw: float) -> tuple[np.ndarray, float]:
        return (p + np.array([0.0, 4.0]), yaw) if t >= 60.0 else (p, yaw)

    ts, err, _, f = run_two(seed, _shifted(9.0, -11.0, until_s=40.0), marker, 0.0, 2.0)
    assert err[ts < 1.5].min() > 10.0  # it did start on the wrong planes
    late = ts >= 10.0
    assert err[late].max() < 0.3, (float(err[late].max()), f.counts, f.fix_counts)
    assert f.fix_counts["plane_matcher"]["accepted"] > 50
    assert f.counts.get("overturned", 0) == 1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_wrong_first_marker_source_is_overturned_by_the_planes(seed: int) -> None:
    """The same with the roles swapped: markers 6 m off from the start, the filter starts
    on them, the right planes from 3 s overturn them within 8 s."""
    ts, err, _, f = run_two(seed, _right, _shifted(-6.0, 1.0), 3.0, 0.0, 40.0)
    assert err[ts < 2.5].min() > 5.0
    assert err[ts >= 11.0].max() < 0.3, (float(err[ts >= 11.0].max()), f.counts)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_wrong_twin_start_is_overturned_with_the_right_yaw(seed: int) -> None:
    """The plane matcher starts on the wrong twin of a building symmetric under a 180 deg
    turn (position mirrored, yaw 180 deg off, its fixes consistent with the motion); the
    right marker fixes from 2 s, whose yaws follow VIO's heading changes, overturn it with
    their yaw: position within 0.3 m and yaw within 3 deg from 10 s on."""
    ts, err, yerr, f = run_two(seed, _twin(np.array([20.0, 5.0])), _right, 0.0, 2.0, 40.0)
    assert yerr[ts < 1.5].min() > math.radians(170.0)
    late = ts >= 10.0
    assert err[late].max() < 0.3, (float(err[late].max()), f.counts)
    assert yerr[late].max() < math.radians(3.0)


# ------------------------------------------------------------------ the start's confirmation
def _started_on_planes() -> tuple[FusionFilter, Callable[[str, float, float], str],
                                   Callable[[], bool]]:
    """A filter started from a plane fix at (0, 0), the device still; `step(source, t, x)`
    feeds VIO and a fix at t; `out()` whether a pose is published."""
    f = FusionFilter(FusionConfig())

    def vio(t_s: float) -> None:
        f.vio(VioPose(int(t_s * S), 0.0, 0.0, 0.0, 0.0, 0.0, 0.01), None, False)

    def step(source: str, t_s: float, x: float) -> str:
        vio(t_s)
        m = fix_msg(int(t_s * S), np.array([x, 0.0]), 0.0,
                    np.diag([0.05**2, 0.05**2, math.radians(1.0) ** 2]))
        fx, _ = fix_from_msg(int(t_s * S), m)
        assert fx is not None
        return f.fix(source, fx, None, 0.0, int(t_s * S), False).status

    def out() -> bool:
        return f.pose(f.vio_last, None, 0.0) is not None and f.map_to_odom() is not None

    assert step("plane_matcher", 0.0, 0.0) == "initialized"
    return f, step, out


def test_a_start_on_one_source_is_withheld_until_confirmed() -> None:
    """Nothing is published while the start rests on one source: a second source's accepted
    fix releases it at once; alone, it is released after start_confirm_s (10 s)."""
    f, step, out = _started_on_planes()
    for t in (1.0, 2.0, 3.0):
        assert step("plane_matcher", t, 0.0) == "accepted"
        assert not out()
    assert step("marker_locator", 3.5, 0.02) == "accepted"
    assert out() and f.support == {"plane_matcher", "marker_locator"}

    f, step, out = _started_on_planes()
    t = 1.0
    while t < 9.9:
        step("plane_matcher", t, 0.0)
        assert not out(), t
        t += 0.5
    step("plane_matcher", 10.0, 0.0)
    assert out()


def test_a_start_another_source_contradicts_stays_withheld() -> None:
    """Marker fixes 5 m off, rejected (the device is still: no VIO motion to overturn the
    planes with), keep the planes' start withheld until start_confirm_s has passed without
    such a contradiction; a contradiction after the release does not withhold it again."""
    f, step, out = _started_on_planes()
    t = 0.5
    while t <= 8.0:
        step("plane_matcher", t, 0.0)
        if t >= 3.0:
            assert step("marker_locator", t, 5.0) == "rejected"
        t += 0.5
    while t < 17.9:
        step("plane_matcher", t, 0.0)
        assert not out(), t
        t += 0.5
    step("plane_matcher", 18.5, 0.0)
    assert out()
    assert step("marker_locator", 19.0, 5.0) == "rejected"
    assert out()


# ------------------------------------------------------------------ the plane yaw bias
def _plane_yaw_biased_run(cfg: FusionConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Planes only, their yaw 2 deg off for the whole walk (the same planes, the same
    orientation error) while claiming 0.5 deg; (yaw errors, yaw sigmas) of the filter at
    every VIO pose after 20 s."""
    w = walk(seed, duration_s=90.0)
    rng = np.random.default_rng(300 + seed)
    f = FusionFilter(cfg)
    errs, sigs = [], []
    for k, t_s in enumerate(w.t):
        t_ns = int(round(t_s * 1e9))
        f.vio(VioPose(t_ns, float(w.p[k, 0]), float(w.p[k, 1]), 0.0, float(w.yaw[k]),
                      float(w.yaw[k]), 0.01), None, False)
        if k % 5 == 0:
            s, sy = 0.05, math.radians(0.5)
            m = fix_msg(t_ns, w.p[k] + rng.normal(0.0, s, 2),
                        float(w.yaw[k] + math.radians(2.0) + rng.normal(0.0, sy)),
                        np.diag([s * s, s * s, sy * sy]))
            fx, _ = fix_from_msg(t_ns, m)
            assert fx is not None
            f.fix("plane_matcher", fx, None, 0.0, t_ns, False)
        if t_s >= 20.0 and f.initialized:
            errs.append(float(wrap_angle(f.x[2] - 0.0)))  # odom = map here: theta's truth 0
            sigs.append(math.sqrt(float(f.P[2, 2])))
    return np.array(errs), np.array(sigs)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_persistent_plane_yaw_error_is_covered_by_the_heading_sigma(seed: int) -> None:
    """With the plane matcher's slowly varying yaw error a state (plane_yaw_bias_sigma_deg
    1.5), the heading's sigma covers a 2 deg plane yaw error the fixes do not own up to
    (|error| within 3 sigma); without the state the filter averages the fixes as independent
    and claims far less (the error beyond 3 sigma)."""
    e, s = _plane_yaw_biased_run(FusionConfig(plane_yaw_bias_sigma_rad=math.radians(1.5)),
                                 seed)
    assert np.all(np.abs(e) <= 3.0 * s), float(np.max(np.abs(e) / s))
    e0, s0 = _plane_yaw_biased_run(FusionConfig(), seed)  # the default: no such state
    assert float(np.median(np.abs(e0) / s0)) > 3.0


# ------------------------------------------------------------------ VIO yaw-rate bias
def _yaw_rate_run(seed: int, cfg: FusionConfig, rate_dps: float = 0.05,
                  fixes_until_s: float = 150.0, end_s: float = 250.0
                  ) -> tuple[float, float]:
    """A walk whose VIO heading turns against the world at rate_dps (odom yaw = true yaw -
    theta0 + rate t, the displacements in that turning frame), honest position + yaw fixes
    at 2 Hz until fixes_until_s, then none. Returns (theta error at end_s, deg; the w
    state at fixes_until_s, deg/s)."""
    w = walk(seed, duration_s=end_s + 1.0)
    rng = np.random.default_rng(200 + seed)
    f = FusionFilter(cfg)
    theta0, rate = 0.7, math.radians(rate_dps)
    odom = np.zeros(2)
    w_at_gap = math.nan
    for k, t_s in enumerate(w.t):
        if t_s > end_s:
            break
        t_ns = int(round(t_s * 1e9))
        drift = -theta0 + rate * t_s  # odom <- map rotation
        if k:
            odom = odom + _rot(drift) @ (w.p[k] - w.p[k - 1] + rng.normal(0.0, 0.002, 2))
        yaw_odom = float(w.yaw[k] + drift)
        f.vio(VioPose(t_ns, float(odom[0]), float(odom[1]), 0.0, yaw_odom, yaw_odom, 0.01),
              None, False)
        if k % 5 == 0 and t_s < fixes_until_s:
            s, sy = 0.05, math.radians(0.5)
            m = fix_msg(t_ns, w.p[k] + rng.normal(0.0, s, 2),
                        float(w.yaw[k] + rng.normal(0.0, sy)), np.diag([s * s, s * s, sy * sy]))
            fx, _ = fix_from_msg(t_ns, m)
            assert fx is not None
            f.fix("relocalization", fx, None, 0.0, t_ns, False)
        elif math.isnan(w_at_gap) and t_s >= fixes_until_s:
            w_at_gap = math.degrees(float(f.x[WT]))
        theta_true = theta0 - rate * t_s
    err = math.degrees(float(wrap_angle(float(f.x[TH]) - theta_true)))
    return err, w_at_gap


@pytest.mark.parametrize("seed", [0, 1])
def test_the_vio_yaw_rate_bias_is_learnt_and_carries_theta_through_a_gap(seed: int) -> None:
    """VIO's heading turning at 0.05 deg/s: with the yaw-rate state (sigma 0.05 deg/s, 300 s)
    the rate is learnt from 150 s of yaw fixes (w = -0.05 deg/s within 30 %) and theta
    follows it through the 100 s without fixes (the Gauss-Markov mean decays by e^(-t/300),
    so 0.4-1.4 deg is left on seeds 0-3); without it theta stays where the last fix left it, 5 deg
    off."""
    on = FusionConfig(vio_yaw_rate_bias_sigma_rad_s=math.radians(0.05),
                      vio_yaw_rate_bias_time_s=300.0)
    err_on, w_on = _yaw_rate_run(seed, on)
    err_off, _ = _yaw_rate_run(seed, FusionConfig())
    assert w_on == pytest.approx(-0.05, rel=0.3)
    assert abs(err_on) < 2.0, err_on
    assert abs(err_off) > 4.0, err_off
