"""The heading filter's learnt field references on seeded synthetic signals: the stored
samples are corrected with the current hard-iron estimate, so what the estimate learns
after a sample was stored does not stay in the references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from indoorloc_core.geometry import wrap_angle
from pdr_fusion.heading import HeadingConfig, HeadingFilter

EARTH_UT = np.array([0.0, 22.0, -40.0])  # magnetic east, north, up (uT)
EARTH_NORM_UT = float(np.linalg.norm(EARTH_UT))
EARTH_DIP_DEG = math.degrees(math.asin(-EARTH_UT[2] / EARTH_NORM_UT))


def _turning(t: float) -> Rotation:
    """A hand-held phone: slow turns of the walker plus a few degrees of roll and pitch."""
    yaw = 1.3 * math.sin(0.12 * t) + 0.04 * t
    return Rotation.from_euler("ZYX", [yaw, 0.06 * math.sin(0.9 * t + 1.0),
                                       0.1 * math.sin(1.3 * t)])


def _run(seconds: float, hard_iron_ut: tuple[float, float, float],
         seed: int = 3) -> tuple[HeadingFilter, float]:
    """A HeadingFilter (walking axis x, true up vector) fed the gyro (100 Hz, 1e-3 rad/s
    noise) and magnetometer (50 Hz, Earth's field + `hard_iron_ut` + 0.4 uT noise) of a
    phone following `_turning`. Returns the filter and its final heading error (rad)."""
    rng = np.random.default_rng(seed)
    h = HeadingFilter(HeadingConfig(), "x")
    dt = 0.01
    r0 = _turning(0.0)
    err = math.nan
    for k in range(int(seconds / dt)):
        t = k * dt
        r1 = _turning(t + dt)
        w = (r0.inv() * r1).as_rotvec() / dt + 1e-3 * rng.standard_normal(3)
        up = tuple(float(v) for v in r0.inv().apply([0.0, 0.0, 1.0]))
        h.propagate(t, dt, (float(w[0]), float(w[1]), float(w[2])), up)
        if k % 2 == 0:
            m = (r0.inv().apply(EARTH_UT) + np.asarray(hard_iron_ut)
                 + 0.4 * rng.standard_normal(3))
            h.mag_update(t, (float(m[0]) * 1e-6, float(m[1]) * 1e-6, float(m[2]) * 1e-6), up)
        if h.initialized:
            x_w = r0.apply([1.0, 0.0, 0.0])
            err = float(wrap_angle(h.psi - math.atan2(x_w[1], x_w[0])))
        r0 = r1
    return h, err


@pytest.mark.parametrize("hard_iron_ut", [(8.0, 0.0, 0.0), (5.0, 5.0, 0.0)])
def test_references_follow_the_hard_iron_estimate(
        hard_iron_ut: tuple[float, float, float]) -> None:
    """A phone whose residual hard iron (8 or 7 uT horizontal, against a 22 uT horizontal
    field) is learnt over its first seconds: the references after 10 s, a median over
    samples most of which were stored before the estimate had converged, are those of the
    Earth's field; with each sample kept as it was corrected at its time they were
    1.6-2.3 uT and 2.1-2.2 deg off (a third of the tolerances' range lost)."""
    h, _ = _run(10.0, hard_iron_ut)
    assert h.ref_ready
    assert h.ref_norm_ut == pytest.approx(EARTH_NORM_UT, abs=1.0)
    assert math.degrees(h.ref_dip_rad) == pytest.approx(EARTH_DIP_DEG, abs=1.0)


def test_learning_the_hard_iron_does_not_restart_the_heading() -> None:
    """The references the heading was started with are re-evaluated with the current
    hard-iron estimate too: learning a 7 uT offset is not a change of field, so it does not
    restart the heading (it did, at ~13 s, with the start's references frozen)."""
    h, err = _run(20.0, (0.0, 7.0, 0.0))
    assert h.counts["restarts"] == 0
    assert abs(math.degrees(err)) < 3.0
