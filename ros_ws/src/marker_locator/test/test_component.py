"""MarkerLocatorComponent on hand-built messages of both flavours (rosbags, rclpy): fixes,
bad images, missing CameraInfo, the marker table, parameters."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from indoorloc_core import msgs
from indoorloc_core.component import ParameterError
from indoorloc_core.geometry import quat_from_yaw
from indoorloc_core.sim.render import encode
from marker_locator.attitude import GRAVITY_MPS2
from marker_locator.component import FIX_TOPIC, MarkerLocatorComponent
from marker_locator.messages import markers_from_array

NS = 1_000_000_000
FLAVOURS = [msgs.ROSBAGS, msgs.RCLPY]
IDS = ["rosbags", "rclpy"]


def marker_table(markers: list[Any], types: msgs.MsgTypes, family: str = "tag36h11") -> Any:
    """/map/markers as map_server publishes it: DELETEALL, then one CUBE per tag."""
    ns = f"fiducials/{family}"
    out = [msgs.line_marker(0, "map", ns, 0, msgs.ACTION_DELETEALL, types=types)]
    for m in markers:
        mk = msgs.line_marker(0, "map", ns, m.id, msgs.ACTION_ADD, types=types)
        mk.type = 1
        mk.pose = msgs.pose((m.x, m.y, m.z), quat_from_yaw(math.radians(m.yaw_deg)), types)
        mk.scale = msgs.vector3((0.01, m.size_m, m.size_m), types)
        out.append(mk)
    return msgs.marker_array(out, types)


def feed_imu(comp: MarkerLocatorComponent, r_map_base: np.ndarray, t_ns: int,
             types: msgs.MsgTypes) -> None:
    f = r_map_base.T @ np.array([0.0, 0.0, GRAVITY_MPS2])
    for i in range(50):
        ts = t_ns - (49 - i) * NS // 100
        comp.handle("/imu/data", ts, msgs.imu(ts, "base_link", f.tolist(), (0.0, 0.0, 0.0),
                                              np.eye(3) * 1e-3, np.eye(3) * 1e-6, types=types))


def imu_after(comp: MarkerLocatorComponent, r_map_base: np.ndarray, t_ns: int,
              types: msgs.MsgTypes) -> list[Any]:
    """One IMU sample 10 ms after `t_ns`: releases the frames waiting for it."""
    f = r_map_base.T @ np.array([0.0, 0.0, GRAVITY_MPS2])
    ts = t_ns + NS // 100
    return comp.handle("/imu/data", ts, msgs.imu(ts, "base_link", f.tolist(), (0.0, 0.0, 0.0),
                                                 np.eye(3) * 1e-3, np.eye(3) * 1e-6,
                                                 types=types))


@pytest.mark.parametrize("types", FLAVOURS, ids=IDS)
def test_marker_table_adapter(types: msgs.MsgTypes, markers: list[Any]) -> None:
    specs, family, skipped = markers_from_array(marker_table(markers, types))
    assert family == "tag36h11" and skipped == 0
    assert sorted(s.id for s in specs) == [3, 17, 42]
    by = {s.id: s for s in specs}
    assert by[42].size_m == pytest.approx(0.30)
    assert by[3].yaw_deg == pytest.approx(90.0)
    assert np.allclose(by[42].corners_map(), markers[2].corners_map())


def test_an_imu_sample_at_the_frames_stamp_releases_it(render: Callable[..., Any],
                                                       markers: list[Any],
                                                       k: np.ndarray) -> None:
    """A frame stamped like an IMU sample (a phone's camera and IMU on one clock) goes as
    soon as that sample is in, with the fix it gets when a later sample releases it."""
    view = render(markers[2], 3.0, 25.0, seed=2)
    t_ns = 20 * NS
    fixes = []
    for release_at in (t_ns, t_ns + NS // 100):
        comp = MarkerLocatorComponent({})
        comp.handle("/map/markers", 0, marker_table(markers, msgs.ROSBAGS))
        r_mb = view.r_map_cam @ comp.locator.config.mounting.r_base_cam.T
        feed_imu(comp, r_mb, t_ns - NS // 100, msgs.ROSBAGS)  # samples up to t - 10 ms
        comp.handle("/camera/camera_info", t_ns, msgs.camera_info(t_ns, "camera", 640, 480, k))
        img = msgs.compressed_image(t_ns, "camera", "jpeg", encode(view.gray, "jpeg", 80))
        assert comp.handle("/camera/image/compressed", t_ns, img) == []  # waits for the IMU
        outs = imu_after(comp, r_mb, release_at - NS // 100, msgs.ROSBAGS)
        assert [o.topic for o in outs] == [FIX_TOPIC]
        p = outs[0].msg.pose.pose.position
        fixes.append((p.x, p.y, *outs[0].msg.pose.covariance))
    assert np.allclose(fixes[0], fixes[1], rtol=0, atol=1e-12)


def test_a_waiting_frame_is_detected_on_arrival(render: Callable[..., Any], markers: list[Any],
                                               k: np.ndarray) -> None:
    """Detection needs no IMU context, so it runs as the frame arrives, while the frame
    waits for its IMU sample; the fix the sample then releases is the one the locator
    gives the frame when it detects the tags itself (a twin fed the same, its waiting
    frame's detections removed)."""
    view = render(markers[2], 3.0, 25.0, seed=2)
    t_ns = 20 * NS
    comps = []
    for _ in range(2):
        comp = MarkerLocatorComponent({})
        comp.handle("/map/markers", 0, marker_table(markers, msgs.ROSBAGS))
        r_mb = view.r_map_cam @ comp.locator.config.mounting.r_base_cam.T
        feed_imu(comp, r_mb, t_ns - NS // 100, msgs.ROSBAGS)
        comp.handle("/camera/camera_info", t_ns, msgs.camera_info(t_ns, "camera", 640, 480, k))
        img = msgs.compressed_image(t_ns, "camera", "jpeg", encode(view.gray, "jpeg", 80))
        assert comp.handle("/camera/image/compressed", t_ns, img) == []  # waits for the IMU
        comps.append(comp)
    frame = comps[0]._waiting[0]
    assert frame.detections is not None
    assert [d.tag_id for d in frame.detections] == [markers[2].id]
    comps[1]._waiting[0] = dataclasses.replace(frame, detections=None)
    outs, outs_twin = (imu_after(c, r_mb, t_ns, msgs.ROSBAGS) for c in comps)
    assert [o.topic for o in outs] == [o.topic for o in outs_twin] == [FIX_TOPIC]
    a, b = outs[0].msg.pose, outs_twin[0].msg.pose
    assert (a.pose.position.x, a.pose.position.y, *a.covariance) == (
        b.pose.position.x, b.pose.position.y, *b.covariance)


@pytest.mark.parametrize("types", FLAVOURS, ids=IDS)
def test_frame_gives_a_fix(types: msgs.MsgTypes, render: Callable[..., Any],
                           markers: list[Any], k: np.ndarray) -> None:
    comp = MarkerLocatorComponent({}, types)
    comp.handle("/map/markers", 0, marker_table(markers, types))
    view = render(markers[2], 3.0, 25.0, seed=2)
    r_mb = view.r_map_cam @ comp.locator.config.mounting.r_base_cam.T
    t_ns = 20 * NS
    feed_imu(comp, r_mb, t_ns - NS // 100, types)  # the IMU up to 10 ms before the image
    img = msgs.compressed_image(t_ns, "camera", "jpeg", encode(view.gray, "jpeg", 80), types)
    info = msgs.camera_info(t_ns, "camera", 640, 480, k, types=types)
    # the image before its CameraInfo (the simulator's order): held; then it waits for an
    # IMU sample at or after its stamp, so that its gravity is the one at its stamp
    assert comp.handle("/camera/image/compressed", t_ns, img) == []
    assert comp.handle("/camera/camera_info", t_ns, info) == []
    outs = imu_after(comp, r_mb, t_ns, types)
    assert [o.topic for o in outs] == [FIX_TOPIC]
    fix = outs[0].msg
    assert fix.header.frame_id == "map" and msgs.stamp_to_ns(fix.header.stamp) == t_ns
    p = fix.pose.pose.position
    assert math.hypot(p.x - view.t_map_cam[0], p.y - view.t_map_cam[1]) < 0.2
    cov = np.asarray(fix.pose.covariance, dtype=float).reshape(6, 6)
    assert np.all(np.isfinite(cov)) and np.all(np.diag(cov) > 0)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # the next image finds the CameraInfo already there
    assert comp.handle("/camera/image/compressed", t_ns + NS // 5, img) == []
    outs = imu_after(comp, r_mb, t_ns + NS // 5, types)
    assert [o.topic for o in outs] == [FIX_TOPIC]
    assert comp.counters.emitted[FIX_TOPIC] == 2


@pytest.mark.parametrize("types", FLAVOURS, ids=IDS)
def test_raw_image_topic(types: msgs.MsgTypes, render: Callable[..., Any], markers: list[Any],
                         k: np.ndarray) -> None:
    comp = MarkerLocatorComponent({"method": "pnp"}, types)
    comp.handle("/map/markers", 0, marker_table(markers, types))
    view = render(markers[2], 2.5, 10.0, seed=3)
    t_ns = 5 * NS
    comp.handle("/camera/camera_info", t_ns, msgs.camera_info(t_ns, "camera", 640, 480, k,
                                                              types=types))
    bgr = np.dstack([view.gray] * 3)
    raw = types("sensor_msgs/msg/Image")(
        header=msgs.header(t_ns, "camera", types), height=480, width=640, encoding="bgr8",
        is_bigendian=0, step=640 * 3,
        data=bgr.reshape(-1).copy() if types.numpy_bytes else bgr.tobytes(),
    )
    assert comp.handle("/camera/image", t_ns, raw) == []
    # no IMU at all: the frame goes once later messages show none is coming
    later = t_ns + NS
    outs = comp.handle("/camera/camera_info", later, msgs.camera_info(later, "camera", 640, 480,
                                                                      k, types=types))
    assert [o.topic for o in outs] == [FIX_TOPIC]


@pytest.mark.parametrize("types", FLAVOURS, ids=IDS)
def test_bad_images_are_counted_drops(types: msgs.MsgTypes, render: Callable[..., Any],
                                      markers: list[Any], k: np.ndarray) -> None:
    comp = MarkerLocatorComponent({}, types)
    comp.handle("/map/markers", 0, marker_table(markers, types))
    comp.handle("/camera/camera_info", 0, msgs.camera_info(0, "camera", 640, 480, k,
                                                           types=types))
    comp.notices.clear()
    data = encode(render(markers[0], 3.0, 0.0).gray, "jpeg", 80)
    for i in range(3):
        bad = msgs.compressed_image(i, "camera", "jpeg", data[: len(data) // 2], types)
        assert comp.handle("/camera/image/compressed", i, bad) == []
    junk = msgs.compressed_image(9, "camera", "jpeg", bytes(range(256)) * 8, types)
    assert comp.handle("/camera/image/compressed", 9, junk) == []
    mono16 = types("sensor_msgs/msg/Image")(
        header=msgs.header(10, "camera", types), height=2, width=2, encoding="mono16",
        is_bigendian=0, step=4, data=np.zeros(8, np.uint8) if types.numpy_bytes else bytes(8))
    assert comp.handle("/camera/image", 10, mono16) == []
    d = comp.counters.dropped
    assert d["truncated_image"] == 3
    assert d["unsupported_format"] == 1
    assert d["unsupported_encoding"] == 1
    # one notice per kind, each naming the problem
    assert len(comp.notices) == 3
    assert any("truncated" in n for n in comp.notices)
    assert any("mono16" in n for n in comp.notices)


def test_missing_camera_info_warns_once(render: Callable[..., Any], markers: list[Any]) -> None:
    comp = MarkerLocatorComponent({"camera_info_grace": 3})
    comp.handle("/map/markers", 0, marker_table(markers, msgs.ROSBAGS))
    comp.notices.clear()
    data = encode(render(markers[0], 3.0, 0.0).gray, "jpeg", 80)
    for i in range(10):
        img = msgs.compressed_image(i * NS, "camera", "jpeg", data)
        assert comp.handle("/camera/image/compressed", i * NS, img) == []
    warn = [n for n in comp.notices if "camera_info" in n]
    assert len(warn) == 1 and "intrinsics" in warn[0]
    assert comp.counters.dropped["no_camera_info"] == 9  # the newest one is still held


def test_no_marker_table_and_unknown_ids(render: Callable[..., Any], markers: list[Any],
                                         k: np.ndarray) -> None:
    comp = MarkerLocatorComponent({})
    data = encode(render(markers[0], 3.0, 25.0, seed=3).gray, "jpeg", 90)
    comp.handle("/camera/camera_info", 0, msgs.camera_info(0, "camera", 640, 480, k))
    comp.handle("/camera/image/compressed", 0, msgs.compressed_image(0, "camera", "jpeg", data))
    assert comp.counters.dropped["no_marker_table"] == 1
    assert any("no marker table" in n for n in comp.notices)
    comp.handle("/map/markers", 0, marker_table([markers[0]], msgs.ROSBAGS))
    comp.notices.clear()
    for i in range(3):
        comp.handle("/camera/image/compressed", i * NS, msgs.compressed_image(
            i * NS, "camera", "jpeg", data))
    assert comp.counters.dropped["unknown_id"] == 2  # the last frame is still waiting
    assert len([n for n in comp.notices if "tag id 17" in n]) == 1


def test_family_mismatch_is_reported(markers: list[Any]) -> None:
    comp = MarkerLocatorComponent({})
    comp.handle("/map/markers", 0, marker_table(markers, msgs.ROSBAGS, family="tag25h9"))
    assert any("tag25h9" in n for n in comp.notices)


def test_parameters(tmp_path: Any) -> None:
    with pytest.raises(ParameterError, match="model"):
        MarkerLocatorComponent({"model_file": str(tmp_path / "none.json")})
    with pytest.raises(ParameterError, match="tag family"):
        MarkerLocatorComponent({"tag_family": "qr"})
    with pytest.raises(ParameterError, match="method"):
        MarkerLocatorComponent({"method": "sonar"})
    comp = MarkerLocatorComponent({})
    with pytest.raises(ParameterError):
        comp.reconfigure({"model_file": str(tmp_path / "none.json")}, 0)
    assert comp.config["model_file"] == ""
    commit = comp.reconfigure({"method": "pnp", "max_corrected_bits": 1}, 0)
    commit()
    assert comp.locator.config.method == "pnp"
    assert comp.locator.detector.max_corrected_bits == 1


def test_pdr_heading_input(render: Callable[..., Any], markers: list[Any], k: np.ndarray) -> None:
    """/pdr/odom's orientation is a heading source (heading_source pdr)."""
    comp = MarkerLocatorComponent({"heading_source": "pdr", "pdr_yaw_offset_deg": 0.0})
    comp.handle("/map/markers", 0, marker_table(markers, msgs.ROSBAGS))
    view = render(markers[2], 4.0, 15.0, seed=4)
    r_mb = view.r_map_cam @ comp.locator.config.mounting.r_base_cam.T
    t_ns = 30 * NS
    feed_imu(comp, r_mb, t_ns - NS // 100, msgs.ROSBAGS)
    from indoorloc_core.geometry import quat_from_rotmat

    cov = np.diag([0.1, 0.1, 0.1, 0.01, 0.01, math.radians(1.0) ** 2])
    comp.handle("/pdr/odom", t_ns, msgs.odometry(t_ns, "pdr_odom", "base_link", (0, 0, 0),
                                                 quat_from_rotmat(r_mb), cov))
    comp.handle("/camera/camera_info", t_ns, msgs.camera_info(t_ns, "camera", 640, 480, k))
    comp.handle("/camera/image/compressed", t_ns, msgs.compressed_image(
        t_ns, "camera", "jpeg", encode(view.gray, "jpeg", 90)))
    outs = imu_after(comp, r_mb, t_ns, msgs.ROSBAGS)
    assert outs and comp.last_fix.heading_source == "pdr"
    assert math.sqrt(comp.last_fix.cov[5, 5]) == pytest.approx(math.radians(1.0))


def test_delivery_order_does_not_change_the_fixes(render: Callable[..., Any],
                                                  markers: list[Any], k: np.ndarray) -> None:
    """Live, the middleware may deliver images before or after the IMU samples around
    them; the fixes must be those of stamp order (the offline runner's)."""
    rng = np.random.default_rng(4)
    stream: list[tuple[int, int, str, Any]] = []  # (stamp, rank, topic, message)
    comp0 = MarkerLocatorComponent({})
    r_bc = comp0.locator.config.mounting.r_base_cam
    for j, (dist, ang) in enumerate(((3.0, 20.0), (3.2, 22.0), (3.4, 25.0), (3.1, 28.0))):
        view = render(markers[2], dist, ang, seed=10 + j)
        t_img = (5 + j) * NS // 5
        r_mb = view.r_map_cam @ r_bc.T
        f = r_mb.T @ np.array([0.0, 0.0, GRAVITY_MPS2])
        for i in range(20):  # 100 Hz with a yaw rate: the tracker and gravity move
            ts = t_img - NS // 5 + i * NS // 100 + 300_000
            a = f + rng.normal(0.0, 0.05, 3)
            stream.append((ts, 0, "/imu/data", msgs.imu(ts, "base_link", a.tolist(),
                                                         (0.0, 0.0, 0.3), np.eye(3) * 1e-3,
                                                         np.eye(3) * 1e-6)))
        stream.append((t_img, 1, "/camera/image/compressed", msgs.compressed_image(
            t_img, "camera", "jpeg", encode(view.gray, "jpeg", 85))))
        stream.append((t_img, 2, "/camera/camera_info", msgs.camera_info(t_img, "camera", 640,
                                                                         480, k)))
    end = max(s[0] for s in stream) + NS
    stream.append((end, 0, "/imu/data", msgs.imu(end, "base_link", (0, 0, GRAVITY_MPS2),
                                                 (0, 0, 0), np.eye(3), np.eye(3))))
    table = marker_table(markers, msgs.ROSBAGS)

    def run(order: list[tuple[int, int, str, Any]]) -> list[tuple[float, ...]]:
        comp = MarkerLocatorComponent({})
        comp.handle("/map/markers", 0, table)
        got = []
        for stamp, _, topic, msg in order:
            for o in comp.handle(topic, stamp, msg):
                p = o.msg.pose.pose.position
                got.append((msgs.stamp_to_ns(o.msg.header.stamp), p.x, p.y, p.z,
                            *np.asarray(o.msg.pose.covariance)[[0, 7, 35]]))
        return sorted(got)

    in_order = run(sorted(stream, key=lambda s: (s[0], s[1])))
    assert len(in_order) == 4
    # the images delayed by up to 0.15 s, i.e. delivered after later IMU samples
    late = sorted(stream, key=lambda s: (s[0] + (150_000_000 if s[2] != "/imu/data" else 0),
                                         s[1]))
    # or the IMU delayed by 0.1 s, i.e. delivered after the images
    lagging = sorted(stream, key=lambda s: (s[0] + (100_000_000 if s[2] == "/imu/data" else 0),
                                            s[1]))
    for other in (late, lagging):
        assert np.allclose(np.array(run(other)), np.array(in_order), rtol=0, atol=1e-9)


def test_the_yaml_documents_every_parameter_with_its_default() -> None:
    from pathlib import Path

    from indoorloc_core.testing import yaml_problems

    path = Path(__file__).resolve().parents[1] / "config" / "marker_locator.yaml"
    assert yaml_problems(path, "marker_locator", MarkerLocatorComponent.params) == []


def test_vio_input_reaches_the_tracker_and_bad_vio_is_counted() -> None:
    comp = MarkerLocatorComponent({})
    assert "/vio/odom" in comp.inputs
    ok = msgs.odometry(NS, "odom", "base_link", (0.0, 0.0, 0.0), quat_from_yaw(0.3), np.eye(6))
    bad = msgs.odometry(2 * NS, "odom", "base_link", (0.0, 0.0, 0.0),
                        (math.nan, 0.0, 0.0, 1.0), np.eye(6))
    assert comp.handle("/vio/odom", NS, ok) == []
    assert comp.handle("/vio/odom", 2 * NS, bad) == []
    assert comp.counters.dropped.get("bad_vio") == 1
    # applied in stamp order once the lag window has passed (an IMU sample 1 s later)
    comp.handle("/imu/data", 3 * NS, msgs.imu(3 * NS, "base_link", (0.0, 0.0, GRAVITY_MPS2),
                                              (0.0, 0.0, 0.0), np.eye(3), np.eye(3)))
    vio = comp.locator.tracker._vio
    assert vio is not None and vio.stamp_ns == NS
