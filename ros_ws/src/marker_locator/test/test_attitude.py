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
    camera_yaw_from_orientation,
    imu_sample,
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
    tr = HeadingTracker(drift_rad_per_s=0.01, max_age_s=100.0, max_gap_s=0.5)
    tr.update(0, 0, rotmat_from_rpy(0.1, -0.2, 0.3), 0.3, 0.01, R_BASE_CAMERA_DEFAULT)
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
        if r_ref is not None and tr.r_map_base is not None and i < 200:
            w = gyro * 0.01
            th = float(np.linalg.norm(w))
            k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]]) / th
            r_ref = r_ref @ (np.eye(3) + math.sin(th) * k + (1.0 - math.cos(th)) * (k @ k))
            assert np.allclose(tr.r_map_base, r_ref, atol=1e-12)
        if i < 200 and not np.all(np.isfinite(gyro)):
            assert tr.r_map_base is None  # a non-finite rate ends the track
            r_ref = None
    assert tr.r_map_base is None and f.ready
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
    tr = HeadingTracker(drift_rad_per_s=math.radians(0.5), max_age_s=30.0, max_gap_s=0.5)
    r_bc = R_BASE_CAMERA_DEFAULT
    r0 = rotmat_from_rpy(0.0, 0.0, 0.2)
    tr.update(0, 0, r0, 0.2, math.radians(1.0), r_bc)
    w = np.array([0.0, 0.0, 0.5])  # turning left at 0.5 rad/s for 1 s
    for i in range(1, 101):
        tr.on_gyro(i * NS // 100, w)
    p = tr.prior(NS, r_bc)
    assert p is not None
    assert p[0] == pytest.approx(0.7, abs=1e-3)
    assert math.degrees(p[1]) == pytest.approx(1.5, abs=1e-6)
    # a measurement fuses by inverse variance; a far-off one restarts the track
    r1 = rotmat_from_rpy(0.0, 0.0, 0.7 + math.radians(1.0))
    tr.update(NS, NS, r1, 0.7 + math.radians(1.0), math.radians(1.5), r_bc)
    p = tr.prior(NS, r_bc)
    assert p is not None and p[0] == pytest.approx(0.7 + math.radians(0.5), abs=1e-6)
    assert p[1] < math.radians(1.5)
    tr.update(NS, NS, rotmat_from_rpy(0, 0, 2.0), 2.0, math.radians(1.0), r_bc)
    p = tr.prior(NS, r_bc)
    assert p is not None and p[0] == pytest.approx(2.0)
    assert tr.prior(40 * NS, r_bc) is None  # too old
