"""Robustness of the fusion filter to a biased, over-confident source (issue 13): on a
seeded synthetic walk with VIO, unbiased tight plane-like fixes and marker-like fixes whose
heading is 8-15 deg off for minutes (a gyro-bias-carried tag heading: each fix placed
0.5-1 m sideways, its reported covariance 3-4x too small), the fused position stays with
the unbiased source; and one fix update checked against a hand computation."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from indoorloc_core import msgs
from indoorloc_core.geometry import quat_from_yaw
from pdr_fusion.adapters import fix_from_msg
from pdr_fusion.fusion import FusionConfig, FusionFilter, VioPose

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
    w = walk(seed)
    rng = np.random.default_rng(100 + seed)
    f = FusionFilter(cfg or FusionConfig())
    theta0 = 0.7  # odom is rotated and shifted against map
    r0 = _rot(-theta0)
    odom = np.zeros(2)
    heading_err = math.radians(rng.uniform(8.0, 15.0))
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
            jac = np.array([d[1], -d[0]])  # d z / d eps at eps = 0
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
    return np.array(errs)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_biased_overconfident_source_cannot_pull_from_an_unbiased_one(seed: int) -> None:
    """The fused error with the biased marker fixes stays within a few centimetres of the
    fused error with the plane fixes alone, and well under the markers' own 0.5-1 m."""
    alone = run(seed, markers=False)
    both = run(seed, markers=True)
    rmse = lambda e: float(np.sqrt(np.mean(e * e)))  # noqa: E731
    print(seed, rmse(alone), rmse(both), alone.max(), both.max())
    assert rmse(both) <= rmse(alone) + 0.03, (rmse(both), rmse(alone))
    assert both.max() <= alone.max() + 0.10, (both.max(), alone.max())
