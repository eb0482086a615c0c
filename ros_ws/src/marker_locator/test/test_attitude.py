"""Gravity filter, heading tracker, IMU adapter, camera mounting."""

from __future__ import annotations

import math

import numpy as np
import pytest

from indoorloc_core import msgs
from indoorloc_core.geometry import R_BASE_CAMERA_DEFAULT, rotmat_from_rpy
from marker_locator.attitude import (
    GRAVITY_MPS2,
    GravityFilter,
    HeadingTracker,
    Mounting,
    TrackerConfig,
    VioSample,
    camera_yaw_from_orientation,
    imu_sample,
    vio_sample,
)

NS = 1_000_000_000


def test_gravity_filter_converges_and_follows_the_gyro() -> None:
    rng = np.random.default_rng(0)
    f = GravityFilter(tau_s=1.0)
    r = rotmat_from_rpy(0.3, -0.2, 1.0)  # tilted phone
    g_b = r.T @ np.array([0.0, 0.0, GRAVITY_MPS2])
    for i in range(50):  # 0.5 s at rest
        f.update(i * NS // 100, g_b + rng.normal(0, 0.03, 3), np.zeros(3))
    assert f.ready
    up = f.up_at(49 * NS // 100)
    assert up is not None
    assert math.degrees(math.acos(float(up @ (r.T @ [0, 0, 1])))) < 0.5
    # turn at 1 rad/s about body x for 0.5 s: the gyro carries the estimate through it
    w = np.array([1.0, 0.0, 0.0])
    for i in range(50, 100):
        rb = r @ rotmat_from_rpy((i - 49) / 100.0, 0.0, 0.0)
        f.update(i * NS // 100, rb.T @ [0.0, 0.0, GRAVITY_MPS2], w)
    r2 = r @ rotmat_from_rpy(0.5, 0.0, 0.0)
    up = f.up_at(99 * NS // 100)
    assert up is not None and math.degrees(math.acos(float(up @ (r2.T @ [0, 0, 1])))) < 1.0
    # a 0.2 s sideways jolt of 3 m/s^2 (17 deg off in direction) moves it a few degrees only:
    # 1 - exp(-0.2 / tau) = 18 % of the way
    for i in range(100, 120):
        f.update(i * NS // 100, r2.T @ [0.0, 0.0, GRAVITY_MPS2] + [3.0, 0.0, 0.0], np.zeros(3))
    up = f.up_at(119 * NS // 100)
    assert up is not None and math.degrees(math.acos(float(up @ (r2.T @ [0, 0, 1])))) < 4.0


def test_gravity_filter_restarts_after_a_gap() -> None:
    f = GravityFilter(max_gap_s=0.5, min_samples=3)
    for i in range(5):
        f.update(i * NS // 100, np.array([0.0, 0.0, GRAVITY_MPS2]), None)
    assert f.up_at(4 * NS // 100) is not None
    assert f.up_at(2 * NS) is None  # stale
    side = np.array([GRAVITY_MPS2, 0.0, 0.0])
    for i in range(3):
        f.update(3 * NS + i * NS // 100, side, None)
    up = f.up_at(3 * NS + 2 * NS // 100)
    assert up is not None and np.allclose(up, [1.0, 0.0, 0.0], atol=1e-9)


def test_gravity_filter_and_tracker_match_the_matrix_formulas() -> None:
    """The per-sample updates run on floats; a second computation with the array
    formulas (np.cross, Rodrigues with K @ K) on random samples, a jolt, non-finite values
    and a gap included, gives the same up direction and rotation."""
    rng = np.random.default_rng(3)
    f = GravityFilter(tau_s=0.8, max_gap_s=0.5, accel_gate=0.5, min_samples=5)
    tr = HeadingTracker(TrackerConfig(bias_sigma_rad_per_s=0.0, max_age_s=100.0))
    tr.update(0, rotmat_from_rpy(0.1, -0.2, 0.3), 0.3, 0.01, R_BASE_CAMERA_DEFAULT)
    g_ref: np.ndarray | None = None
    r_ref = rotmat_from_rpy(0.1, -0.2, 0.3)
    n = 0
    t_prev = None
    t = 0
    for i in range(400):
        t += NS // 100 if i != 200 else NS  # one 1 s gap
        acc = rng.normal(0.0, 1.0, 3) + [0.0, 0.0, GRAVITY_MPS2]
        if i % 37 == 5:
            acc = acc + [6.0, 0.0, 0.0]  # a jolt: not blended
        gyro = rng.normal(0.0, 0.7, 3)
        if i % 53 == 7:
            gyro[1] = math.nan
        f.update(t, acc, gyro)
        tr.on_gyro(t, gyro)
        # reference: the filter's equations on arrays
        dt = 0.0 if t_prev is None else (t - t_prev) * 1e-9
        t_prev = t
        if g_ref is None or dt > 0.5:
            g_ref, n = None, 0
        g = g_ref
        if g is not None and np.all(np.isfinite(gyro)):
            g = g + np.cross(g, gyro) * dt
            g = g / np.linalg.norm(g)
        norm = float(np.linalg.norm(acc))
        if abs(norm - GRAVITY_MPS2) <= 0.5 * GRAVITY_MPS2:
            n += 1
            g = acc / norm if g is None else g + min(max(dt / 0.8, 1.0 / n), 1.0) * (
                acc / norm - g)
            g = g / np.linalg.norm(g)
        g_ref = g
        assert f.up_base is not None and g_ref is not None
        assert np.allclose(f.up_base, g_ref, atol=1e-12)
        if r_ref is not None and tr.r_map_base is not None and i < 200 and \
                np.all(np.isfinite(gyro)):
            w = gyro * (0.02 if i % 53 == 8 else 0.01)  # after a skipped sample: 20 ms
            th = float(np.linalg.norm(w))
            k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]]) / th
            r_ref = r_ref @ (np.eye(3) + math.sin(th) * k + (1.0 - math.cos(th)) * (k @ k))
            assert np.allclose(tr.r_map_base, r_ref, atol=1e-12)
    assert tr.dropped == 8  # the non-finite rates were skipped and counted
    assert tr.r_map_base is None and f.ready  # the 1 s gap ended the track
    f.update(t + 1, [math.inf, 0.0, 0.0], None)  # ignored
    assert f.stamp_ns == t


@pytest.mark.parametrize("types", [msgs.ROSBAGS, msgs.RCLPY], ids=["rosbags", "rclpy"])
def test_imu_adapter_flags(types: msgs.MsgTypes) -> None:
    m = msgs.imu(5, "base_link", (0.1, 0.2, 9.8), None, np.eye(3) * 1e-3, types=types)
    s = imu_sample(m, 5)
    assert s.gyro is None and s.orientation is None
    q = (0.0, 0.0, math.sin(0.4), math.cos(0.4))
    m = msgs.imu(5, "base_link", (0, 0, 9.8), (0, 0, 0.1), np.eye(3), np.eye(3), q,
                 np.diag([1e-4, 1e-4, 0.01]), types=types)
    s = imu_sample(m, 5)
    assert s.gyro is not None and s.orientation == pytest.approx(q)
    assert s.yaw_var_rad2 == pytest.approx(0.01)


def test_mounting_and_camera_yaw() -> None:
    assert np.allclose(Mounting.from_params().r_base_cam, R_BASE_CAMERA_DEFAULT)
    back = Mounting.from_params(yaw_deg=180.0)
    q = (0.0, 0.0, math.sin(0.25), math.cos(0.25))  # base yaw 0.5 rad
    assert camera_yaw_from_orientation(q, R_BASE_CAMERA_DEFAULT) == pytest.approx(0.5)
    yaw_back = camera_yaw_from_orientation(q, back.r_base_cam)
    assert yaw_back is not None
    assert math.cos(yaw_back - (0.5 + math.pi)) == pytest.approx(1.0)


def test_heading_tracker_carries_and_fuses() -> None:
    cfg = TrackerConfig(bias_sigma_rad_per_s=0.0, gyro_noise_rad_per_sqrt_s=math.radians(0.1),
                        scale_sigma=0.0, max_age_s=30.0)
    tr = HeadingTracker(cfg)
    r_bc = R_BASE_CAMERA_DEFAULT
    tr.update(0, rotmat_from_rpy(0.0, 0.0, 0.2), 0.2, math.radians(1.0), r_bc)
    w = np.array([0.0, 0.0, 0.5])  # turning left at 0.5 rad/s for 1 s
    for i in range(1, 101):
        tr.on_gyro(i * NS // 100, w, np.array([0.0, 0.0, 1.0]))
    p = tr.prior(NS, r_bc)
    assert p is not None
    assert p[0] == pytest.approx(0.7, abs=1e-3)
    # sigma^2 = r (the start) + q_g t: no fixed drift rate, the noise model's
    var = math.radians(1.0) ** 2 + math.radians(0.1) ** 2 * 1.0
    assert p[1] == pytest.approx(math.sqrt(var), rel=1e-5)  # (+ the bias random walk)
    # a later view of other tags: the update fuses (S = P00 + 2 P05 + P55 + r); a far-off one
    # restarts the track
    r1 = rotmat_from_rpy(0.0, 0.0, 0.7 + math.radians(1.0))
    assert tr.update(NS, r1, 0.7 + math.radians(1.0), math.radians(1.5), r_bc, (7,)) == "update"
    p2 = tr.prior(NS, r_bc)
    assert p2 is not None and p[0] < p2[0] < 0.7 + math.radians(1.0)
    assert p2[1] < p[1]
    assert tr.update(NS, rotmat_from_rpy(0, 0, 2.0), 2.0, math.radians(1.0), r_bc, (7,)) \
        == "restart"
    p = tr.prior(NS, r_bc)
    assert p is not None and abs(p[0] - 2.0) < 3 * p[1]
    assert tr.prior(40 * NS, r_bc) is None  # too old


def test_heading_tracker_update_matches_a_hand_computed_kalman_step() -> None:
    """One gyro prediction and one tag update against the textbook equations, computed
    here with filterpy's KalmanFilter on the error state (F, Q, H, R as in the class doc)."""
    from filterpy.kalman import KalmanFilter

    cfg = TrackerConfig(gyro_noise_rad_per_sqrt_s=0.01, bias_sigma_rad_per_s=0.02,
                        bias_rw_rad_per_s_sqrt_s=0.001, scale_sigma=0.01,
                        tag_bias_tau_s=5.0)
    tr = HeadingTracker(cfg)
    r_bc = R_BASE_CAMERA_DEFAULT
    r0 = rotmat_from_rpy(0.0, 0.0, 0.3)
    up = np.array([0.0, 0.0, 1.0])
    tr.on_gyro(0, np.zeros(3), up)
    assert tr.update(0, r0, 0.3, 0.02, r_bc, (1,), 0.015) == "start"
    kf = KalmanFilter(dim_x=6, dim_z=1)
    kf.x = np.zeros((6, 1))
    kf.P = tr.p.copy()  # after the start: [r + sc^2, -sc^2; -sc^2, sc^2] on (yaw, c)
    assert kf.P[0, 0] == pytest.approx(0.02 ** 2 + 0.015 ** 2)
    w = np.array([0.01, -0.02, 0.4])
    dt = 0.5
    tr.on_gyro(int(dt * NS), w, up)
    f = np.eye(6)
    f[0, 1:4] = -dt * up
    f[0, 4] = -dt * w[2]
    kf.F = f
    kf.Q = np.diag([0.01 ** 2 * dt, *[0.001 ** 2 * dt] * 3, 0.0, 0.0])
    kf.predict()
    assert np.allclose(tr.p, kf.P, atol=1e-15)
    # a second view of the same tags 0.5 s later: c carried with phi = exp(-dt / tau)
    phi = math.exp(-dt / 5.0)
    a = np.eye(6)
    a[5, 5] = phi
    kf.P = a @ kf.P @ a.T
    kf.P[5, 5] += 0.015 ** 2 * (1 - phi * phi)
    prior = tr.prior(int(dt * NS), r_bc)
    assert prior is not None
    z = prior[0] + 0.01
    assert tr.update(int(dt * NS), r0, z, 0.02, r_bc, (1,), 0.015) == "update"
    kf.H = np.array([[1.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
    kf.R = np.array([[0.02 ** 2]])
    kf.update(np.array([[0.01]]))  # joseph form is filterpy's default update
    assert np.allclose(tr.p, kf.P, atol=1e-15)
    assert np.allclose(tr.bias, kf.x[1:4, 0], atol=1e-15)
    assert tr.scale == pytest.approx(float(kf.x[4, 0]), abs=1e-15)
    assert tr.tag_bias == pytest.approx(float(kf.x[5, 0]), abs=1e-15)
    post = tr.prior(int(dt * NS), r_bc)
    assert post is not None and post[0] - prior[0] == pytest.approx(float(kf.x[0, 0]), abs=1e-12)


def _biased_walk(tr: HeadingTracker, seed: int, bias_rps: float, vio: bool = False,
                 vio_until_s: float = 1e9) -> list[tuple[float, float, float]]:
    """A synthetic walk: yaw(t) = 0.3 sin(0.2 t) + turns, a gyro with a constant bias about
    the vertical and white noise at 100 Hz; tag headings (noise 0.5 deg, a slowly varying
    0.5 deg error per tag) every 0.2 s in the first 12 s, none after. Returns (t, yaw
    error, sigma) once a second."""
    rng = np.random.default_rng(seed)
    r_bc = R_BASE_CAMERA_DEFAULT
    up = np.array([0.0, 0.0, 1.0])

    def yaw_at(t: float) -> float:
        return 0.3 * math.sin(0.2 * t) + (0.8 if t > 20.0 else 0.0) * min(t - 20.0, 2.0) / 2.0

    out = []
    c_tag = {k: math.radians(0.5) * rng.standard_normal() for k in range(10)}
    for i in range(0, 4001):  # 40 s
        t = i / 100.0
        rate = (yaw_at(t + 0.005) - yaw_at(t - 0.005)) / 0.01
        gyro = np.array([0.0, 0.0, rate + bias_rps]) + 1e-3 * rng.standard_normal(3)
        tr.on_gyro(i * NS // 100, gyro, up)
        if vio and t <= vio_until_s and i % 3 == 0:
            y = yaw_at(t)
            tr.on_vio(VioSample(i * NS // 100, (0.0, 0.0, math.sin(y / 2), math.cos(y / 2))))
        if t <= 12.0 and i % 20 == 0:
            key = (i // 300,)  # another tag every 3 s
            z = yaw_at(t) + c_tag[key[0]] + math.radians(0.5) * rng.standard_normal()
            tr.update(i * NS // 100, rotmat_from_rpy(0, 0, z), z, math.radians(0.5), r_bc, key,
                      math.radians(0.5))
        if i % 100 == 0 and t > 12.0:
            p = tr.prior(i * NS // 100, r_bc)
            assert p is not None
            e = math.atan2(math.sin(p[0] - yaw_at(t)), math.cos(p[0] - yaw_at(t)))
            out.append((t, e, p[1]))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_heading_tracker_learns_the_gyro_bias(seed: int) -> None:
    """A 0.8 deg/s bias about the vertical: the tag headings of the first 12 s teach it, so
    28 s later the carried heading is still within a few degrees (the raw gyro would be
    22 deg off) and its sigma covers the error; a filter without the bias state fails."""
    bias = math.radians(0.8)
    tr = HeadingTracker(TrackerConfig(max_age_s=60.0))
    res = _biased_walk(tr, seed, bias)
    assert tr.bias[2] == pytest.approx(bias, abs=math.radians(0.15))
    errs = np.array([e for _, e, _ in res])
    sig = np.array([s for _, _, s in res])
    assert math.degrees(float(np.max(np.abs(errs)))) < 5.0
    assert float(np.mean((errs / sig) ** 2)) < 9.0  # honest (a 3-sigma bound on average)
    # the sigma grows from the bias uncertainty: wider at the end than after the tags
    assert sig[-1] > sig[0]
    no_bias = HeadingTracker(TrackerConfig(bias_sigma_rad_per_s=0.0, max_age_s=60.0))
    errs0 = np.array([e for _, e, _ in _biased_walk(no_bias, seed, bias)])
    assert math.degrees(float(np.max(np.abs(errs0)))) > 15.0


def test_heading_tracker_uses_vio_rotation_and_falls_back_to_the_gyro() -> None:
    """With /vio/odom the gyro's bias does not move the heading; when VIO stops, the gyro
    carries it again (with the bias it had learnt before, here none: VIO came first)."""
    bias = math.radians(1.0)
    tr = HeadingTracker(TrackerConfig(max_age_s=60.0))
    res = _biased_walk(tr, 5, bias, vio=True)
    assert math.degrees(max(abs(e) for _, e, _ in res)) < 1.0
    assert all(s < math.radians(3.0) for _, _, s in res)
    # VIO until 25 s: after that the gyro (bias not learnt: the tags came while VIO
    # carried the heading) drifts, and the sigma says so
    tr2 = HeadingTracker(TrackerConfig(max_age_s=60.0))
    res2 = _biased_walk(tr2, 5, bias, vio=True, vio_until_s=25.0)
    late = [(e, s) for t, e, s in res2 if t >= 35.0]
    assert math.degrees(max(abs(e) for e, _ in late)) > 5.0
    assert all(abs(e) < 3.0 * s for e, s in late)


def test_heading_tracker_ignores_bad_gyro_and_vio() -> None:
    tr = HeadingTracker(TrackerConfig())
    r_bc = R_BASE_CAMERA_DEFAULT
    tr.on_gyro(0, np.zeros(3), None)
    tr.update(0, np.eye(3), 0.0, 0.01, r_bc)
    for i in range(1, 50):
        g = np.array([math.nan, 0.0, 0.0]) if i % 7 == 0 else np.array([0.0, 0.0, 0.1])
        tr.on_gyro(i * NS // 100, g, None)
        if i % 3 == 0:
            tr.on_vio(VioSample(i * NS // 100, (math.nan, 0.0, 0.0, 1.0)))
    assert tr.dropped == 7 + 16
    p = tr.prior(49 * NS // 100, r_bc)
    assert p is not None and all(math.isfinite(v) for v in (p[0], p[1]))
    assert np.all(np.isfinite(tr.p)) and np.all(np.isfinite(tr.r_map_base))
    assert tr.update(49 * NS // 100, np.eye(3), math.nan, 0.01, r_bc) == "rejected"
    msg = msgs.odometry(5, "odom", "base_link", (0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0),
                        np.eye(6))
    assert vio_sample(msg, 5) is None
