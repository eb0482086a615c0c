"""Message adapters on hand-built messages of both flavours (rosbags dataclasses through
indoorloc_core.msgs' defaults, rclpy messages through msgs.RCLPY), and the component
through the offline runner on a short simulated recording."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from indoorloc_core import bagio, msgs
from indoorloc_core.geometry import quat_from_yaw
from indoorloc_core.offline import run_offline
from pdr_fusion import adapters
from pdr_fusion.component import PdrFusionComponent
from pdr_fusion.synthetic import TruthFixSource

FLAVOURS = [pytest.param(msgs.ROSBAGS, id="rosbags"), pytest.param(msgs.RCLPY, id="rclpy")]
T = 1_700_000_000_000_000_000


@pytest.fixture(params=FLAVOURS)
def types(request: pytest.FixtureRequest) -> msgs.MsgTypes:
    t: msgs.MsgTypes = request.param
    if t is msgs.RCLPY:
        pytest.importorskip("sensor_msgs.msg")
    return t


def test_imu_with_and_without_gyro(types: msgs.MsgTypes) -> None:
    cov = np.eye(3) * 1e-4
    m = msgs.imu(T, "base_link", (0.1, 0.2, 9.8), (0.01, 0.02, 0.03), cov, cov, types=types)
    assert adapters.imu_sample(m) == ((0.1, 0.2, 9.8), (0.01, 0.02, 0.03))
    no_gyro = msgs.imu(T, "base_link", (0.1, 0.2, 9.8), None, cov, types=types)
    assert adapters.imu_sample(no_gyro) == ((0.1, 0.2, 9.8), None)
    bad = msgs.imu(T, "base_link", (0.1, math.nan, 9.8), (0, 0, 0), cov, cov, types=types)
    assert adapters.imu_sample(bad) is None
    bad_gyro = msgs.imu(T, "base_link", (0.1, 0.2, 9.8), (0, math.inf, 0), cov, cov, types=types)
    assert adapters.imu_sample(bad_gyro) is None


def test_magnetic_field(types: msgs.MsgTypes) -> None:
    m = msgs.magnetic_field(T, "base_link", (2e-5, 1e-5, -4e-5), np.eye(3) * 1e-13, types)
    assert adapters.mag_sample(m) == (2e-5, 1e-5, -4e-5)
    z = msgs.magnetic_field(T, "base_link", (0.0, 0.0, 0.0), np.eye(3), types)
    assert adapters.mag_sample(z) is None


def test_vio_pose(types: msgs.MsgTypes) -> None:
    cov = np.diag([0.04, 0.09, 0.01, 1e-4, 1e-4, 1e-3])
    m = msgs.odometry(T, "odom", "base_link", (1.0, 2.0, 0.3), quat_from_yaw(0.5), cov,
                      types=types)
    v = adapters.vio_pose(T, m, (1.0, 0.0, 0.0))
    assert v is not None
    assert (v.x, v.y, v.z) == (1.0, 2.0, 0.3)
    assert v.yaw == pytest.approx(0.5) and v.axis_yaw == pytest.approx(0.5)
    assert v.sigma_xy == pytest.approx(0.3)
    side = adapters.vio_pose(T, m, (0.0, 1.0, 0.0))
    assert side is not None and side.axis_yaw == pytest.approx(0.5 + math.pi / 2)
    zero_q = msgs.odometry(T, "odom", "base_link", (1.0, 2.0, 0.3), (0, 0, 0, 0), cov,
                           types=types)
    assert adapters.vio_pose(T, zero_q, (1.0, 0.0, 0.0)) is None


def test_fix_with_and_without_yaw(types: msgs.MsgTypes) -> None:
    cov = np.diag([0.01, 0.04, 0.25, 1e6, 1e6, math.radians(2.0) ** 2])
    m = msgs.pose_with_covariance_stamped(T, "map", (3.0, 4.0, 1.2), quat_from_yaw(-1.0), cov,
                                          types)
    fx, why = adapters.fix_from_msg(T, m)
    assert fx is not None and why == ""
    assert (fx.x, fx.y) == (3.0, 4.0) and fx.yaw == pytest.approx(-1.0)
    assert np.allclose(fx.cov_xy, np.diag([0.01, 0.04]))
    assert fx.yaw_var == pytest.approx(math.radians(2.0) ** 2) and fx.z_var == 0.25
    cov[5, 5] = -1.0
    m2 = msgs.pose_with_covariance_stamped(T, "map", (3.0, 4.0, 1.2), quat_from_yaw(-1.0), cov,
                                           types)
    fx2, _ = adapters.fix_from_msg(T, m2)
    assert fx2 is not None and math.isinf(fx2.yaw_var)
    other = msgs.pose_with_covariance_stamped(T, "odom", (3.0, 4.0, 0.0), (0, 0, 0, 1), cov,
                                              types)
    assert adapters.fix_from_msg(T, other) == (None, "frame_id 'odom', expected 'map'")
    zero = msgs.pose_with_covariance_stamped(T, "map", (3.0, 4.0, 0.0), (0, 0, 0, 1),
                                             np.zeros((6, 6)), types)
    none, why = adapters.fix_from_msg(T, zero)
    assert none is None and "positive definite" in why


def test_builders_withhold_nan_and_build_diagnostics(types: msgs.MsgTypes) -> None:
    cov = np.eye(6) * 0.01
    good = adapters.odometry(T, "map", "base_link", (1.0, 2.0, 0.0), (0, 0, 0, 1), cov, types)
    assert good is not None and good.header.frame_id == "map"
    assert adapters.odometry(T, "map", "base_link", (math.nan, 2.0, 0.0), (0, 0, 0, 1), cov,
                             types) is None
    assert adapters.transform(T, "map", "odom", (1.0, math.inf), 0.0, 0.1, types) is None
    tf = adapters.transform(T, "map", "odom", (1.0, 2.0), 0.0, 0.1, types)
    assert tf is not None and tf.child_frame_id == "odom"
    st = adapters.step_vector(T, 0.6, -0.1, types)
    assert st is not None and st.header.frame_id == "pdr_odom" and st.vector.x == 0.6
    arr = adapters.diagnostic_array(T, [(adapters.STALE, "pdr_fusion: /vio/odom", "stale",
                                         {"age_s": 1.5, "received": 3})], types)
    s = arr.status[0]
    assert adapters.diagnostic_level(s) == adapters.STALE
    assert {kv.key: kv.value for kv in s.values} == {"age_s": "1.5", "received": "3"}


def test_component_through_the_offline_runner(sim_demo: Path, tmp_path: Path) -> None:
    """The component as the offline runner drives it: every output present, in its frame,
    finite, with real covariances; steps close to the simulator's count."""
    comp = PdrFusionComponent({"magnetic_declination_deg": 3.5})
    src = TruthFixSource({"period_s": 3.0, "sigma_m": 0.1, "seed": 1})
    report = run_offline(sim_demo / "input", tmp_path / "out", [comp, src])
    for topic in ("/localization/odom", "/localization/map_to_odom", "/pdr/steps",
                  "/pdr/odom", "/diagnostics"):
        assert report.outputs.get(topic, 0) > 0, topic
    frames = {"/localization/odom": ("map", "base_link"), "/pdr/odom": ("pdr_odom", "base_link")}
    for topic, (frame, child) in frames.items():
        n = 0
        for m in bagio.iter_messages(tmp_path / "out", {topic}):
            assert m.msg.header.frame_id == frame and m.msg.child_frame_id == child
            cov = np.asarray(m.msg.pose.covariance).reshape(6, 6)
            assert np.all(np.isfinite(cov)) and np.all(np.diag(cov) > 0)
            assert np.all(np.linalg.eigvalsh(0.5 * (cov + cov.T)) > -1e-12)
            n += 1
        assert n > 100
    tf = next(iter(bagio.iter_messages(tmp_path / "out", {"/localization/map_to_odom"}))).msg
    assert tf.header.frame_id == "map" and tf.child_frame_id == "odom"
    import json

    truth_steps = json.loads((sim_demo / "scenario.json").read_text())["summary"]["steps"]
    steps = report.outputs["/pdr/steps"]
    assert abs(steps - truth_steps) <= 0.2 * truth_steps


def test_the_yaml_documents_every_parameter_with_its_default() -> None:
    from indoorloc_core.testing import yaml_problems

    path = Path(__file__).resolve().parents[1] / "config" / "pdr_fusion.yaml"
    assert yaml_problems(path, "pdr_fusion", PdrFusionComponent.params) == []
