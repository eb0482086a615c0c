"""The ROS-free PDR core on seeded synthetic signals: gravity, step detection against known
step times, step length, heading filter (bias estimation, tilt compensation, magnetic
disturbance rejection)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from indoorloc_core.geometry import rotmat_from_rpy, wrap_angle
from pdr_fusion.gravity import GravityEstimator
from pdr_fusion.heading import HeadingConfig, HeadingFilter, azimuth_rate, mag_heading
from pdr_fusion.pdr import PdrEngine
from pdr_fusion.steps import StepConfig, StepDetector, StepLengthModel

G = 9.80665


def walking_signal(step_times: np.ndarray, t: np.ndarray, amp: float = 2.5,
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """Vertical acceleration with one heel-strike pulse per step (a Gaussian of 60 ms),
    a smaller second bump 0.15 s later, a negative swing between, and white noise."""
    a = np.zeros_like(t)
    for ts in step_times:
        a += amp * np.exp(-0.5 * ((t - ts) / 0.06) ** 2)
        a += 0.4 * amp * np.exp(-0.5 * ((t - ts - 0.15) / 0.04) ** 2)
        a -= 0.8 * amp * np.exp(-0.5 * ((t - ts - 0.3) / 0.1) ** 2)
    if rng is not None:
        a += 0.15 * rng.standard_normal(t.size)
    return a


def detect(signal: np.ndarray, t: np.ndarray, cfg: StepConfig | None = None) -> np.ndarray:
    det = StepDetector(cfg)
    out = []
    for ti, si in zip(t, signal):
        out.extend(e.t_s for e in det.update(float(ti), float(si)))
    return np.array(out)


def match(detected: np.ndarray, truth: np.ndarray, tol_s: float = 0.12) -> tuple[int, int]:
    """(true positives, false positives) with one-to-one matching within tol_s."""
    used = np.zeros(truth.size, bool)
    fp = 0
    for d in detected:
        j = int(np.argmin(np.abs(truth - d)))
        if abs(truth[j] - d) <= tol_s and not used[j]:
            used[j] = True
        else:
            fp += 1
    return int(used.sum()), fp


def test_steps_found_at_their_times_while_cadence_changes() -> None:
    rng = np.random.default_rng(1)
    # 1.5 Hz rising to 2.4 Hz (slow to brisk walking), uneven 100 Hz sampling
    periods = np.linspace(1 / 1.5, 1 / 2.4, 80)
    steps = 2.0 + np.cumsum(periods)
    t = np.cumsum(rng.uniform(0.008, 0.012, int((steps[-1] + 2.0) / 0.01)))
    sig = walking_signal(steps, t, rng=rng)
    det = detect(sig, t)
    tp, fp = match(det, steps)
    assert tp >= steps.size - 1  # at most the bout's very first step lost
    assert fp == 0
    assert np.median(np.abs(det - steps[np.searchsorted(steps, det - 0.12)])) < 0.03


def test_adaptive_threshold_follows_weaker_steps() -> None:
    rng = np.random.default_rng(2)
    steps = 1.0 + np.arange(60) * 0.55
    t = np.arange(0.0, steps[-1] + 2.0, 0.01)
    amp = np.where(np.arange(60) < 30, 4.0, 1.2)  # a strong then a soft walker
    sig = sum(walking_signal(np.array([s]), t, a) for s, a in zip(steps, amp))
    sig = sig + 0.1 * rng.standard_normal(t.size)
    tp, fp = match(detect(sig, t), steps)
    # a sudden threefold drop costs at most the steps until the threshold has followed
    assert tp >= 57 and fp == 0


def test_isolated_and_irregular_peaks_are_not_steps() -> None:
    t = np.arange(0.0, 20.0, 0.01)
    # handling the phone: four big irregular bumps, then standing still
    sig = walking_signal(np.array([1.0, 1.9, 2.3, 3.9]), t, amp=4.0)
    assert detect(sig, t).size == 0


def test_bout_consistency_rejects_handling_around_a_walk() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 40.0, 0.01)
    # picking the phone up: three irregular bumps; then a walk of 0.55 s steps with one
    # step missing (a 1.1 s gap, which breaks the bout); then the phone is taken out of
    # the pocket: a bump 1.0 s after the last step and irregular ones after it
    before = np.array([0.3, 1.1, 1.5])
    walk = 3.2 + np.arange(40) * 0.55
    walk = np.delete(walk, 20)
    after = walk[-1] + np.array([1.0, 1.45, 2.3, 2.65])
    sig = walking_signal(np.concatenate([before, walk, after]), t, amp=3.0, rng=rng)
    det = StepDetector()
    stamps, delays = [], []
    for ti, si in zip(t, sig):
        for e in det.update(float(ti), float(si)):
            stamps.append(e.t_s)
            delays.append(float(ti) - e.t_s)
    tp, fp = match(np.array(stamps), walk)
    assert tp == walk.size  # every step kept, the first of each bout included
    assert fp == 0  # no handling bump counted
    # a bout's first step is published once the bout is confirmed (min_walk_steps - 1
    # periods and one minimum interval later), the others one minimum interval after
    # their peak
    assert max(delays) <= 3 * 0.55 + 0.6 * 0.55 + 0.15
    assert np.median(delays) <= 0.6 * 0.55 + 0.15
    # without the break rule the bump after the walk is counted as a step
    tp, fp = match(detect(sig, t, StepConfig(break_ratio=100.0)), walk)
    assert fp >= 1


def test_bout_is_emitted_at_once_with_its_own_stamps() -> None:
    t = np.arange(0.0, 6.0, 0.01)
    steps = np.array([1.0, 1.5, 2.0, 2.5, 3.0, 3.5])
    det = StepDetector(StepConfig(min_walk_steps=4))
    bursts = []
    for ti, si in zip(t, walking_signal(steps, t)):
        ev = det.update(float(ti), float(si))
        if ev:
            bursts.append([e.t_s for e in ev])
    assert len(bursts[0]) == 4 and bursts[0][0] == pytest.approx(1.0, abs=0.05)
    assert all(len(b) == 1 for b in bursts[1:])
    assert det.count == 6


def test_step_frequency_per_step() -> None:
    t = np.arange(0.0, 8.0, 0.005)
    steps = np.array([1.0, 1.5, 2.0, 2.5, 2.9, 3.3, 3.7])
    det = StepDetector()
    ev = []
    for ti, si in zip(t, walking_signal(steps, t)):
        ev.extend(det.update(float(ti), float(si)))
    f = [e.frequency_hz for e in ev]
    assert f[1] == pytest.approx(2.0, rel=0.05) and f[-1] == pytest.approx(2.5, rel=0.05)


def test_step_length_model_is_the_published_formula() -> None:
    m = StepLengthModel(height_m=1.80)
    for f in (1.5, 1.8, 2.2):
        # Tian et al. 2016 as published
        ref = 0.7 + 0.371 * (1.80 - 1.75) + 0.227 * (f - 1.79) * 1.80 / 1.75
        assert m.length_m(f) == pytest.approx(ref, abs=2e-3)
    assert StepLengthModel(height_m=1.6).length_m(1.8) < m.length_m(1.8)


def test_gravity_of_a_tilted_phone_and_vertical_acceleration() -> None:
    r = rotmat_from_rpy(math.radians(25.0), math.radians(-40.0), 1.0)
    f_body = r.T @ np.array([0.0, 0.0, G])
    for gyro in (None, (0.0, 0.0, 0.0)):
        g = GravityEstimator()
        for _ in range(500):
            g.update(0.01, tuple(f_body), gyro)
        assert np.allclose(g.up_b, f_body / G, atol=1e-6)
        bump = r.T @ np.array([0.0, 0.0, G + 1.5])
        assert g.vertical_accel(tuple(bump)) == pytest.approx(1.5, abs=1e-3)


def test_gravity_tracks_a_rotation_with_the_gyro() -> None:
    g = GravityEstimator()
    g.update(0.0, (0.0, 0.0, G), (0.0, 0.0, 0.0))
    w = 1.0  # rad/s about body x for 0.5 s: the specific force follows; with the gyro the
    # estimate turns with it at once
    for k in range(50):
        roll = w * 0.01 * (k + 1)
        f = rotmat_from_rpy(roll, 0.0, 0.0).T @ np.array([0.0, 0.0, G])
        g.update(0.01, tuple(f), (w, 0.0, 0.0))
    assert np.allclose(g.up_b, f / G, atol=2e-3)


def test_azimuth_rate_matches_numerical_derivative() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        rpy = rng.uniform(-0.6, 0.6, 3)
        w = rng.normal(0.0, 1.0, 3)
        axis = (1.0, 0.0, 0.0)
        dt = 1e-6
        r0 = rotmat_from_rpy(*rpy)
        wx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        r1 = r0 @ (np.eye(3) + wx * dt)
        az = [math.atan2(rr[1, 0], rr[0, 0]) for rr in (r0, r1)]
        up_b = tuple(r0.T @ np.array([0.0, 0.0, 1.0]))
        num = float(wrap_angle(az[1] - az[0])) / dt
        assert azimuth_rate(tuple(w), up_b, axis) == pytest.approx(num, abs=1e-4)


def test_tilt_compensated_magnetometer_heading() -> None:
    field = np.array([0.0, 20e-6, -44e-6])  # magnetic north, dipping
    for yaw in (-2.0, 0.3, 1.4):
        r = rotmat_from_rpy(0.3, -0.2, yaw)
        up_b = tuple(r.T @ np.array([0.0, 0.0, 1.0]))
        psi = mag_heading(tuple(r.T @ field), up_b, (1.0, 0.0, 0.0))
        az = math.atan2(r[1, 0], r[0, 0])
        assert psi is not None and float(wrap_angle(psi - az)) == pytest.approx(0.0, abs=1e-9)


def _run_heading(bias_rps: float, seconds: float, anomaly: tuple[float, float] | None = None,
                 seed: int = 4) -> tuple[HeadingFilter, list[float]]:
    """A phone turning slowly (level), gyro with a bias, magnetometer at 50 Hz; an optional
    anomaly window (t0, t1) adds 25 uT sideways. Returns the filter and the heading
    errors (rad) over time."""
    rng = np.random.default_rng(seed)
    h = HeadingFilter(HeadingConfig(), "x")
    up = (0.0, 0.0, 1.0)
    earth = np.array([0.0, 22e-6, -43e-6])
    errs = []
    dt = 0.01
    for k in range(int(seconds / dt)):
        t = k * dt
        rate = 0.3 * math.sin(0.2 * t)
        yaw = -1.5 * math.cos(0.2 * t) + 1.5
        h.propagate(t, dt, (0.0, 0.0, rate + bias_rps + 1e-3 * rng.standard_normal()), up)
        if k % 2 == 0:
            b_map = earth.copy()
            if anomaly is not None and anomaly[0] <= t <= anomaly[1]:
                b_map += np.array([25e-6, 0.0, 5e-6])
            c, s = math.cos(yaw), math.sin(yaw)
            b_body = np.array([c * b_map[0] + s * b_map[1], -s * b_map[0] + c * b_map[1],
                               b_map[2]]) + 0.3e-6 * rng.standard_normal(3)
            h.mag_update(t, tuple(b_body), up)
        if h.initialized:
            errs.append(float(wrap_angle(h.psi - (yaw + math.pi / 2 - math.pi / 2))))
    return h, errs


def test_heading_filter_estimates_the_gyro_bias() -> None:
    bias = math.radians(0.4)
    h, errs = _run_heading(bias, 120.0)
    assert h.bias == pytest.approx(bias, abs=math.radians(0.05))
    assert abs(errs[-1]) < math.radians(2.0)
    assert h.counts["accepted"] > 100


def test_magnetic_disturbance_is_detected_and_skipped() -> None:
    bias = math.radians(0.2)
    h, errs = _run_heading(bias, 90.0, anomaly=(50.0, 70.0))
    # the anomaly would turn the magnetic heading by ~45 deg: the filter must not follow
    err = np.degrees(np.abs(errs))
    assert err.max() < 4.0
    assert h.counts["rejected"] > 500


def test_pdr_engine_walks_a_square() -> None:
    """A level phone walking 4 x 10 steps around a square (turning 90 deg left between
    sides): the dead-reckoned path closes, steps point the right way."""
    rng = np.random.default_rng(5)
    eng = PdrEngine()
    dt = 0.01
    t = 0.0
    yaw = 0.0
    field = np.array([0.0, 22e-6, -43e-6])
    steps = []
    plan: list[tuple[float, float]] = [(3.0, 0.0)]  # (duration, yaw rate)
    for _ in range(4):
        plan += [(10 * 0.55, 0.0), (2.0, math.pi / 4)]
    step_times = []
    tt = 3.0
    for dur, rate in plan[1:]:
        if rate == 0.0:
            step_times += list(tt + 0.275 + 0.55 * np.arange(10))
        tt += dur
    st = np.array(step_times)
    total = tt + 2.0
    k = 0
    while t < total:
        rate = 0.0
        acc = 0.0
        tt = 3.0
        for dur, r in plan[1:]:
            if tt <= t < tt + dur:
                rate = r
            tt += dur
        acc = float(walking_signal(st[np.abs(st - t) < 1.0], np.array([t]))[0])
        yaw += rate * dt
        f = (0.05 * rng.standard_normal(), 0.05 * rng.standard_normal(), G + acc)
        steps += eng.imu(int(t * 1e9), f, (0.0, 0.0, rate + 1e-3 * rng.standard_normal()))
        if k % 2 == 0:
            c, s = math.cos(yaw), math.sin(yaw)
            b = (c * field[0] + s * field[1], -s * field[0] + c * field[1], field[2])
            eng.mag(int(t * 1e9), b)
        t += dt
        k += 1
    assert len(steps) == 40
    first = steps[:10]
    # walking along +x of the body at yaw 0 = magnetic east
    assert all(abs(float(wrap_angle(s.heading_rad))) < math.radians(5) for s in first)
    closure = math.hypot(eng.x_m, eng.y_m)
    assert closure < 0.1 * eng.distance_m
    cov = eng.position_cov()
    assert np.all(np.linalg.eigvalsh(cov) > 0)

