"""The VIO drift rate measured from the accepted transforms (drift_rate.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plane_matcher.drift_rate import DriftRateEstimator, StaleDirections


def _walk(rate: float, rng: np.random.Generator, n: int = 400, step_m: float = 0.6,
          fix_sigma_m: float = 0.0) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """Accepted transforms of a straight walk in odom whose VIO drifts `rate` m/m in a
    direction that turns slowly: the map position of the device, c, is its odom position
    plus the accumulated drift (yaw 0), plus fix noise."""
    out, drift, path = [], np.zeros(2), 0.0
    heading = rng.uniform(-math.pi, math.pi)
    for _ in range(n):
        path += step_m
        heading += rng.normal(0.0, 0.05)
        drift = drift + rate * step_m * np.array([math.cos(heading), math.sin(heading)])
        a = np.array([path, 0.0])
        c = a + drift + rng.normal(0.0, fix_sigma_m, 2)
        out.append((path, a, np.array([c[0], c[1], 0.0])))
    return out


def test_the_rate_by_hand() -> None:
    """Two transforms 10 m apart whose corrections differ by (0.3, 0.4): one sample,
    |delta|^2 / (2 ds^2) = 0.25 / 200; the average moves from the prior by
    min(1, 10 / 30) of the way."""
    est = DriftRateEstimator(0.02, 10.0, 30.0)
    est.add(5.0, np.array([1.0, 2.0]), np.array([11.0, 12.0, 0.0]))
    # yaw 0: transform j carries the device at (11, 2) to (21, 12); measured (21.3, 12.4)
    est.add(15.0, np.array([11.0, 2.0]), np.array([21.3, 12.4, 0.0]))
    sample = 0.25 / 200.0
    want = 0.02**2 + (sample - 0.02**2) * (10.0 / 30.0)
    assert est.samples == 1
    assert math.isclose(est.rate_per_m, math.sqrt(want), rel_tol=1e-12)
    assert math.isclose(est.scale, math.sqrt(want) / 0.02, rel_tol=1e-12)


def test_a_rotated_transform_is_carried_by_its_yaw() -> None:
    """Transform j with yaw 90 deg carries an odom step (10, 0) to a map step (0, 10)."""
    est = DriftRateEstimator(0.02, 10.0, 10.0)
    est.add(0.0, np.array([0.0, 0.0]), np.array([5.0, 5.0, math.pi / 2]))
    est.add(10.0, np.array([10.0, 0.0]), np.array([5.0, 15.0, math.pi / 2]))
    assert est.samples == 1 and est.rate_per_m < 1e-9


def test_the_rate_follows_the_drift_from_either_side_of_the_prior() -> None:
    """Seeded walks drifting 0.005 and 0.06 m/m, fixes with 3 cm noise: starting from the
    configured 0.02 the estimate ends within 40 % of each."""
    for rate, seed in ((0.005, 1), (0.06, 2)):
        est = DriftRateEstimator(0.02, 10.0, 30.0)
        for path, a, x in _walk(rate, np.random.default_rng(seed), fix_sigma_m=0.03):
            est.add(path, a, x)
        assert est.samples > 100
        assert 0.6 * rate < est.rate_per_m < 1.4 * rate, (rate, est.rate_per_m)


def test_a_relock_is_not_drift_and_a_loss_restarts_the_pairs() -> None:
    est = DriftRateEstimator(0.02, 10.0, 30.0)
    est.add(0.0, np.array([0.0, 0.0]), np.array([0.0, 0.0, 0.0]))
    est.add(10.0, np.array([10.0, 0.0]), np.array([15.0, 0.0, 0.0]))  # 5 m jump: a relock
    assert est.samples == 0 and est.rejected == 1 and est.rate_per_m == 0.02
    est.reset_pairs()
    est.add(20.0, np.array([20.0, 0.0]), np.array([20.0, 0.0, 0.0]))
    assert est.samples == 0  # nothing earlier to pair with after the loss
    # non-finite input is ignored
    est.add(float("nan"), np.array([0.0, 0.0]), np.array([0.0, 0.0, 0.0]))
    assert est.samples == 0 and math.isfinite(est.rate_per_m)


def test_stale_directions_grow_linearly_and_fresh_planes_reset_them() -> None:
    """Along a direction no fresh plane constrains the floor grows as sqrt(2) rate x D
    (linear, not sqrt); fresh information across (along y) keeps that direction at its
    own (C^-1 + F)^-1; fresh information along x resets it; `floor` only adds what the
    match's covariance lacks."""
    sd = StaleDirections()
    f_across = np.diag([0.0, 1.0 / 0.05**2])  # fresh walls parallel to x: constrain y
    assert np.allclose(sd.update(0.0, 0.01, f_across), 0.0)
    r = math.sqrt(2.0) * 0.01
    for d in (10.0, 20.0, 40.0):
        c = sd.update(d, 0.01, f_across)
        assert math.sqrt(c[0, 0]) == pytest.approx(r * d, rel=1e-9)  # linear in D
        assert c[1, 1] < 0.05**2 and abs(c[0, 1]) < 1e-12
    # one fresh cross wall (constrains x) pulls the along sigma down to about its own
    c = sd.update(40.0, 0.01, np.diag([1.0 / 0.05**2, 1.0 / 0.05**2]))
    want = 1.0 / (1.0 / (r * 40.0) ** 2 + 1.0 / 0.05**2)
    assert c[0, 0] == pytest.approx(want, rel=1e-9)
    c = sd.update(50.0, 0.01, f_across)  # and it grows again from there
    assert math.sqrt(c[0, 0]) == pytest.approx(math.sqrt(want) + r * 10.0, rel=1e-6)
    p = np.diag([0.04, 0.01])
    out = StaleDirections.floor(p, np.diag([0.09, 0.0001]))
    assert np.allclose(out, np.diag([0.09, 0.01]))  # raised along x only
    assert np.allclose(StaleDirections.floor(p, np.diag([0.01, 0.0])), p)  # never lowered
    sd.reset()
    assert np.allclose(sd.update(100.0, 0.01, np.zeros((2, 2))), 0.0)
