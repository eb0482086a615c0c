"""Tests of the simulator core (indoorloc_core.sim): buildings, walk, sensor models, and the
recordings `scenario.run` writes. Seeded and short (a 25 s corridor walk with images)."""

from __future__ import annotations

import json
import math
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from indoorloc_core import bagio, geometry, mapsrc, msgs
from indoorloc_core.errors import ScenarioError
from indoorloc_core.sim import buildings, scenario, sensors, trajectory

SHORT_S = 25.0


def _fallback_render_module() -> types.ModuleType:
    """A stand-in for sim/render.py with the same API (only used if it is missing)."""
    mod = types.ModuleType("indoorloc_core.sim.render")

    class FrameRenderer:
        def __init__(
            self, markers: Any, walls: Any, k: Any, width: int, height: int, seed: int = 0
        ) -> None:
            self.width, self.height = width, height

        def render(
            self,
            r_map_cam: Any,
            t_map_cam: Any,
            rng: np.random.Generator,
            motion_blur_px: float = 0.0,
        ) -> np.ndarray:
            base = int(100 + 50 * math.tanh(float(t_map_cam[0]) / 10.0))
            img = np.full((self.height, self.width), base, np.uint8)
            return np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)

    def encode(img: np.ndarray, fmt: str = "jpeg", quality: int = 80) -> bytes:
        import cv2

        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        assert ok
        return bytes(buf.tobytes())

    mod.FrameRenderer = FrameRenderer  # type: ignore[attr-defined]
    mod.encode = encode  # type: ignore[attr-defined]
    return mod


@pytest.fixture(scope="module", autouse=True)
def _renderer() -> Any:
    try:
        import indoorloc_core.sim.render  # noqa: F401

        yield
    except ImportError:
        with pytest.MonkeyPatch.context() as mp:
            mp.setitem(sys.modules, "indoorloc_core.sim.render", _fallback_render_module())
            yield


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("sim") / "corridor"
    res = scenario.run("corridor_loop", 7, out, duration_s=SHORT_S)
    return out, res


@pytest.fixture(scope="module")
def short_msgs(short_run: tuple[Path, dict[str, Any]]) -> list[bagio.BagMessage]:
    return list(bagio.iter_messages(short_run[0] / "input"))


def _of(ms: list[bagio.BagMessage], topic: str) -> list[bagio.BagMessage]:
    return [m for m in ms if m.topic == topic]


def _raw_stream(bag_dir: Path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with open(next(bag_dir.glob("*.mcap")), "rb") as fh:
        return [
            (ch.topic, m.log_time, bytes(m.data))
            for _, ch, m in make_reader(fh).iter_messages(log_time_order=True)
        ]


# --------------------------------------------------------------------------- buildings
def test_unknown_scenario_is_an_error(tmp_path: Path) -> None:
    known = ", ".join(sorted(scenario.SCENARIOS))
    with pytest.raises(ScenarioError, match=rf"unknown scenario 'nope' \(known: {known}\)"):
        scenario.run("nope", 0, tmp_path / "x")
    assert not (tmp_path / "x").exists()
    assert {"corridor_loop", "office", "corridor_demo"} <= set(scenario.SCENARIOS)
    assert all(isinstance(d, str) and d for d in scenario.SCENARIOS.values())


def test_bad_options_are_errors(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="seed"):
        scenario.simulate("office", -1)
    with pytest.raises(ScenarioError, match="loops must be 1"):
        scenario.simulate("office", 0, loops=2)
    with pytest.raises(ScenarioError, match="duration_s"):
        scenario.simulate("office", 0, duration_s=0.0)


def test_corridor_checkpoints_are_3_35_m_apart() -> None:
    b = buildings.corridor_loop()
    assert b.route_closed
    assert b.route_length_m == pytest.approx(107.2)
    assert len(b.checkpoint_s) == 32
    gaps = np.diff(np.sort(b.checkpoint_s))
    assert np.allclose(gaps, 3.35) and np.sort(b.checkpoint_s)[0] + 107.2 - np.sort(b.checkpoint_s)[
        -1
    ] == pytest.approx(3.35)
    cp = b.checkpoints
    d = np.linalg.norm(np.diff(np.vstack([cp, cp[:1]]), axis=0), axis=1)
    straight = (np.abs(np.diff(np.vstack([cp, cp[:1]])[:, 0])) < 1e-9) | (
        np.abs(np.diff(np.vstack([cp, cp[:1]])[:, 1])) < 1e-9
    )
    assert np.allclose(d[straight], 3.35)
    assert straight.sum() >= 28
    # every checkpoint is on a straight stretch, clear of the corners
    corners = buildings.corner_arc_positions(b.route, True)
    rel = np.abs((b.checkpoint_s[:, None] - corners[None, :] + 53.6) % 107.2 - 53.6)
    assert rel.min() > 0.85
    # overall footprint of the corridor ring and its width
    w = b.walls
    ring = (
        (w[:, [1, 3]].min(axis=1) >= -0.01)
        & (w[:, [1, 3]].max(axis=1) <= 15.01)
        & (w[:, [0, 2]].min(axis=1) >= -0.01)
        & (w[:, [0, 2]].max(axis=1) <= 45.01)
    )
    xs, ys = w[ring][:, [0, 2]], w[ring][:, [1, 3]]
    assert xs.max() - xs.min() == pytest.approx(45.0) and ys.max() - ys.min() == pytest.approx(15.0)
    assert _nearest_wall(w, np.array([[20.0, 1.6]]))[0] == pytest.approx(1.6)


def _nearest_wall(walls: np.ndarray, pts: np.ndarray) -> np.ndarray:
    a, b = walls[:, :2], walls[:, 2:]
    ab = b - a
    t = np.clip(
        np.einsum("pnk,nk->pn", pts[:, None] - a[None], ab) / np.einsum("nk,nk->n", ab, ab), 0, 1
    )
    return np.asarray(
        np.linalg.norm(pts[:, None] - (a[None] + t[..., None] * ab[None]), axis=2).min(1)
    )


def test_corridor_is_not_180_degree_symmetric_but_repetitive() -> None:
    w = buildings.corridor_loop().walls
    rot = np.column_stack([45.0 - w[:, 0], 15.0 - w[:, 1], 45.0 - w[:, 2], 15.0 - w[:, 3]])
    mid = 0.5 * (rot[:, :2] + rot[:, 2:])
    off = _nearest_wall(w, mid)
    assert np.sum(off > 0.3) >= 5  # several features have no counterpart when rotated
    # but the door niches of the long corridors repeat every 6.5 m
    south = w[(np.abs(w[:, 1] + 0.2) < 1e-9) & (np.abs(w[:, 3] + 0.2) < 1e-9)]
    starts = np.sort(np.minimum(south[:, 0], south[:, 2]))
    assert np.sum(np.isclose(np.diff(starts), 6.5)) >= 3


def _same_segment_set(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    """Every segment of `a` is a segment of `b` (either direction) within `tol`, and back."""

    def covered(x: np.ndarray, y: np.ndarray) -> bool:
        fwd = np.abs(x[:, None, :] - y[None, :, :]).max(2)
        rev = np.abs(x[:, None, :] - y[None, :, [2, 3, 0, 1]]).max(2)
        return bool(np.all(np.minimum(fwd, rev).min(1) <= tol))

    return covered(a, b) and covered(b, a)


def test_symmetric_corridor_maps_onto_itself_under_a_half_turn() -> None:
    b = buildings.corridor_symmetric()
    assert scenario.SCENARIOS["corridor_symmetric"] and b.markers == ()
    w = b.walls
    assert len(w) >= 40
    lo, hi = np.minimum(w[:, :2], w[:, 2:]).min(0), np.maximum(w[:, :2], w[:, 2:]).max(0)
    centre = 0.5 * (lo + hi)
    assert np.allclose(centre, (20.0, 8.0))
    assert _same_segment_set(w, buildings.half_turn(w, centre), 1e-9)
    assert _same_segment_set(b.clutter, buildings.half_turn(b.clutter, centre), 1e-9)
    # but it is not symmetric under a mirror or a half turn about another point
    assert not _same_segment_set(w, buildings.half_turn(w, centre + (1.0, 0.0)), 0.3)
    mirror = np.column_stack([2 * centre[0] - w[:, 0], w[:, 1], 2 * centre[0] - w[:, 2], w[:, 3]])
    assert not _same_segment_set(w, mirror, 0.3)
    # the checkpoints and the route map onto themselves; checkpoints 3.125 m apart on a loop
    cp = b.checkpoints
    turned = 2 * centre - cp
    assert np.abs(cp[:, None] - turned[None]).max(2).min(1).max() < 1e-9
    assert b.route_closed and b.route_length_m == pytest.approx(100.0)
    assert np.allclose(np.diff(np.sort(b.checkpoint_s)), 3.125)
    assert _nearest_wall(w, cp).min() > 1.0
    # magnetic disturbances in twin pairs (the Earth's field alone tells the twins apart)
    pos = np.array([m.position for m in b.mag_sources])
    mom = np.array([m.moment_am2 for m in b.mag_sources])
    tp = np.column_stack([2 * centre[0] - pos[:, 0], 2 * centre[1] - pos[:, 1], pos[:, 2]])
    tm = mom * (-1.0, -1.0, 1.0)
    j = np.abs(pos[:, None] - tp[None]).max(2).argmin(1)
    assert np.allclose(pos[j], tp) and np.allclose(mom[j], tm)


def test_symmetric_corridor_simulates() -> None:
    sim = scenario.simulate("corridor_symmetric", 0, duration_s=40.0)
    assert sim.spec.loops == 2 and sim.building.name == "corridor_symmetric"
    assert len(sim.checkpoints) >= 5
    assert sim.plane_stats.created_wall >= 10
    assert len(sim.imu.t) > 3900 and len(sim.mag.t) > 1900
    assert len(sim.cam_idx) > 70
    full = scenario.simulate("corridor_symmetric", 0, duration_s=1.0)
    assert full.traj.path_length_m == pytest.approx(200.0, abs=6.0)  # two laps of 100 m


def test_markers_face_the_corridor() -> None:
    for b in (buildings.corridor_loop(), buildings.office()):
        ids = [m.id for m in b.markers]
        assert len(ids) == len(set(ids)) >= 10
        walls = b.walls
        for m in b.markers:
            assert 0.2 <= m.size_m <= 0.3 and m.z == pytest.approx(1.5)
            c = np.array([m.x, m.y])
            assert _nearest_wall(walls, c[None])[0] < 0.01  # on a wall
            ahead = c + 1.0 * m.normal[:2]
            assert _nearest_wall(walls, ahead[None])[0] > 0.5  # open space in front


def test_office_route_stays_clear_of_walls() -> None:
    b = buildings.office()
    tr = trajectory.generate(b, 1, trajectory.WalkParams(), np.random.default_rng(3))
    assert _nearest_wall(b.walls, tr.pos[::20, :2]).min() > 0.7
    assert _nearest_wall(b.walls, b.checkpoints).min() > 0.9
    assert len(tr.stops) == len(b.checkpoint_s) == 17


# --------------------------------------------------------------------------- walk
def test_walk_is_a_pedestrian() -> None:
    b = buildings.corridor_loop()
    tr = trajectory.generate(b, 1, trajectory.WalkParams(), np.random.default_rng(5))
    speed = np.linalg.norm(tr.vel[:, :2], axis=1)
    walking = speed > 0.9
    assert 1.0 <= np.median(speed[walking]) <= 1.4
    assert speed.max() < 1.7
    assert np.abs(tr.omega_b[:, 2]).max() < 2.0  # smooth turns
    assert 1.7 <= tr.params["cadence_hz"] <= 2.0
    # steps at the cadence while walking
    gaps = np.diff(tr.step_times)
    assert 0.45 < np.median(gaps) < 0.65
    # standing on every checkpoint for 1-2 s, within a few cm of it
    for st in tr.stops[1:-1]:
        assert 1.0 <= st.t_end_s - st.t_start_s <= 2.0
    for st in tr.stops:
        m = (tr.t >= st.t_start_s) & (tr.t <= st.t_end_s)
        assert np.linalg.norm(tr.pos[m, :2] - st.checkpoint_xy, axis=1).max() < 0.03
        assert speed[m].max() < 1e-3
    # phone held ahead, camera a little down, a few degrees of sway
    assert 0.0 < np.degrees(np.median(tr.rpy[:, 1])) < 15.0
    assert np.degrees(np.abs(tr.rpy[:, 0])).max() < 8.0


def test_rotation_helpers_match_geometry() -> None:
    rng = np.random.default_rng(0)
    rpy = rng.uniform(-1.0, 1.0, (20, 3))
    mats = trajectory.rotmats_from_rpy(rpy)
    quats = trajectory.quats_from_rpy(rpy)
    for k in range(20):
        ref = geometry.rotmat_from_rpy(*rpy[k])
        assert np.allclose(mats[k], ref)
        assert np.allclose(quats[k], geometry.quat_from_rotmat(ref), atol=1e-12)
    # body rates against a finite difference of the rotation matrices
    t = np.linspace(0.0, 2.0, 2001)
    path = np.column_stack([0.3 * np.sin(3 * t), 0.2 * np.cos(2 * t), t * t])
    w = trajectory.body_rates(path, float(t[1] - t[0]))
    r = trajectory.rotmats_from_rpy(path)
    k = 1000
    d = (r[k].T @ (r[k + 1] - r[k - 1])) / (2 * (t[1] - t[0]))
    assert np.allclose([d[2, 1], d[0, 2], d[1, 0]], w[k], atol=1e-5)


# --------------------------------------------------------------------------- recording
def test_output_layout(short_run: tuple[Path, dict[str, Any]]) -> None:
    out, res = short_run
    assert sorted(p.name for p in out.iterdir()) == [
        "input",
        "markers.csv",
        "scenario.json",
        "truth.csv",
        "walls.csv",
    ]
    assert (out / "input" / "metadata.yaml").is_file()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no leftovers
    b = buildings.corridor_loop()
    assert np.allclose(mapsrc.load_walls(out / "walls.csv"), b.walls, atol=1e-4)
    assert [m.id for m in mapsrc.load_markers(out / "markers.csv")] == [m.id for m in b.markers]
    lines = (out / "truth.csv").read_text().splitlines()
    assert lines[0] == "t,x,y,z,yaw"
    assert len(lines) - 1 == res["message_counts"]["/ground_truth/pose"]
    info = json.loads((out / "scenario.json").read_text())
    assert info["scenario"] == "corridor_loop" and info["seed"] == 7
    for key in ("walk", "vio", "planes", "imu", "mag", "camera"):
        assert info["parameters"][key]
    assert info["parameters"]["imu"]["gyro_noise_rps"] > 0
    assert res["duration_s"] == pytest.approx(SHORT_S, abs=0.05)
    assert res["path_length_m"] > 10.0
    assert res["sim_time_s"] > 0 and res["recording_bytes"] > 0


def test_topics_types_and_frames(
    short_run: tuple[Path, dict[str, Any]], short_msgs: list[bagio.BagMessage]
) -> None:
    out, res = short_run
    want = {
        "/vio/odom": ("nav_msgs/msg/Odometry", "odom"),
        "/vio/planes": ("visualization_msgs/msg/MarkerArray", None),
        "/imu/data": ("sensor_msgs/msg/Imu", "base_link"),
        "/imu/mag": ("sensor_msgs/msg/MagneticField", "base_link"),
        "/camera/image/compressed": ("sensor_msgs/msg/CompressedImage", "camera"),
        "/camera/camera_info": ("sensor_msgs/msg/CameraInfo", "camera"),
        "/ground_truth/pose": ("geometry_msgs/msg/PoseStamped", "map"),
        "/ground_truth/checkpoint": ("geometry_msgs/msg/PointStamped", "map"),
    }
    tops = bagio.topics(out / "input")
    assert {k: v.msgtype for k, v in tops.items()} == {k: v[0] for k, v in want.items()}
    assert {k: v.count for k, v in tops.items()} == res["message_counts"]
    for m in short_msgs:
        frame = want[m.topic][1]
        if frame is not None:
            assert m.msg.header.frame_id == frame
            assert msgs.stamp_to_ns(m.msg.header.stamp) == m.stamp_ns  # stamp == bag time
        if m.topic == "/vio/odom":
            assert m.msg.child_frame_id == "base_link"
    for topic in want:
        stamps = [m.stamp_ns for m in _of(short_msgs, topic)]
        assert stamps and np.all(np.diff(stamps) > 0), topic
    rates = {t: len(_of(short_msgs, t)) / SHORT_S for t in want}
    assert rates["/imu/data"] == pytest.approx(100, rel=0.02)
    assert rates["/imu/mag"] == pytest.approx(50, rel=0.02)
    assert rates["/vio/odom"] == pytest.approx(30, rel=0.02)
    assert 1.0 <= rates["/vio/planes"] <= 5.0
    assert 2.0 <= rates["/camera/image/compressed"] <= 10.0
    imu_t = np.diff([m.stamp_ns for m in _of(short_msgs, "/imu/data")])
    assert imu_t.min() > 0 and imu_t.std() > 0  # strictly increasing, a little uneven


def test_camera_frames(short_msgs: list[bagio.BagMessage]) -> None:
    imgs = _of(short_msgs, "/camera/image/compressed")
    infos = _of(short_msgs, "/camera/camera_info")
    assert [m.stamp_ns for m in imgs] == [m.stamp_ns for m in infos]
    vio_stamps = {m.stamp_ns for m in _of(short_msgs, "/vio/odom")}
    assert all(m.stamp_ns in vio_stamps for m in imgs)  # images are VIO frames
    info = infos[0].msg
    assert (info.width, info.height) == (640, 480)
    assert info.k[0] == pytest.approx(500.0) and info.distortion_model == "plumb_bob"
    assert imgs[0].msg.format == "jpeg"
    import cv2

    img = cv2.imdecode(np.asarray(imgs[0].msg.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (480, 640)


def test_plane_markers_follow_the_contract(short_msgs: list[bagio.BagMessage]) -> None:
    history: dict[int, list[tuple[int, float]]] = {}
    for m in _of(short_msgs, "/vio/planes"):
        for mk in m.msg.markers:
            assert mk.type == msgs.LINE_LIST and len(mk.points) == 2
            assert mk.header.frame_id == "odom" and mk.ns == "planes"
            assert msgs.stamp_to_ns(mk.header.stamp) == m.stamp_ns
            assert mk.action in (msgs.ACTION_ADD, msgs.ACTION_DELETE)
            length = math.hypot(mk.points[1].x - mk.points[0].x, mk.points[1].y - mk.points[0].y)
            if mk.action == msgs.ACTION_DELETE:
                assert mk.id in history  # only planes that were announced are deleted
            history.setdefault(mk.id, []).append((mk.action, length))
    assert len(history) >= 10
    grown = [h for h in history.values() if sum(a == 0 for a, _ in h) >= 3]
    assert grown  # ids stay while planes grow
    growth = [max(x for a, x in h if a == 0) - h[0][1] for h in grown]
    assert max(growth) > 1.0 and min(growth) > 0.0
    # each message carries only changes: an id is never sent twice with the same extent
    for h in history.values():
        adds = [x for a, x in h if a == 0]
        assert all(abs(b - a) > 1e-9 for a, b in zip(adds, adds[1:]))


def test_imu_at_rest_and_covariances(short_msgs: list[bagio.BagMessage]) -> None:
    t0 = short_msgs[0].stamp_ns
    rest = [m.msg for m in _of(short_msgs, "/imu/data") if m.stamp_ns - t0 < 2.5e9]
    acc = np.array(
        [[a.linear_acceleration.x, a.linear_acceleration.y, a.linear_acceleration.z] for a in rest]
    )
    assert np.linalg.norm(acc, axis=1).mean() == pytest.approx(9.81, abs=0.4)
    assert acc[:, 2].mean() > 9.0  # level-ish phone: gravity on +z
    walking = [m.msg for m in _of(short_msgs, "/imu/data") if 10e9 < m.stamp_ns - t0 < 20e9]
    az = np.array([a.linear_acceleration.z for a in walking])
    assert az.std() > 0.8  # the step bounce
    for m in _of(short_msgs, "/imu/data")[:50]:
        assert m.msg.orientation_covariance[0] == -1.0
        assert np.all(np.diag(np.reshape(m.msg.angular_velocity_covariance, (3, 3))) > 0)
        assert np.all(np.diag(np.reshape(m.msg.linear_acceleration_covariance, (3, 3))) > 0)
    for m in _of(short_msgs, "/vio/odom")[::100]:
        assert np.all(np.diag(np.reshape(m.msg.pose.covariance, (6, 6))) > 0)
        assert np.all(np.diag(np.reshape(m.msg.twist.covariance, (6, 6))) > 0)
    for m in _of(short_msgs, "/imu/mag")[::100]:
        assert np.all(np.diag(np.reshape(m.msg.magnetic_field_covariance, (3, 3))) > 0)
        b = m.msg.magnetic_field
        assert 20e-6 < math.sqrt(b.x**2 + b.y**2 + b.z**2) < 90e-6  # tesla, Earth-like


def test_checkpoint_messages(
    short_run: tuple[Path, dict[str, Any]], short_msgs: list[bagio.BagMessage]
) -> None:
    cps = _of(short_msgs, "/ground_truth/checkpoint")
    assert len(cps) >= 3
    gt = {m.stamp_ns: m.msg.pose.position for m in _of(short_msgs, "/ground_truth/pose")}
    gt_t = np.array(sorted(gt))
    b = buildings.corridor_loop()
    for m in cps:
        p = m.msg.point
        assert p.z == 0.0
        assert np.min(np.linalg.norm(b.checkpoints - [p.x, p.y], axis=1)) < 1e-9
        near = gt[int(gt_t[np.argmin(np.abs(gt_t - m.stamp_ns))])]
        assert math.hypot(near.x - p.x, near.y - p.y) < 0.05
    xy = np.array([[m.msg.point.x, m.msg.point.y] for m in cps])
    assert np.allclose(np.linalg.norm(np.diff(xy, axis=0), axis=1), 3.35)


def test_vio_is_the_drift_transform_of_the_truth() -> None:
    sim = scenario.simulate("corridor_loop", 11, duration_s=60.0)
    v, tr = sim.vio, sim.truth
    c, s = np.cos(v.drift_yaw), np.sin(v.drift_yaw)
    px = c * tr.pos[:, 0] - s * tr.pos[:, 1] + v.drift_t[:, 0]
    py = s * tr.pos[:, 0] + c * tr.pos[:, 1] + v.drift_t[:, 1]
    assert np.allclose(px, v.pos[:, 0]) and np.allclose(py, v.pos[:, 1])
    assert np.allclose(v.rpy[:, 2] - tr.rpy[:, 2], v.drift_yaw)
    # gravity-aligned: roll and pitch follow the truth to a small jitter
    assert np.degrees(np.abs(v.rpy[:, :2] - tr.rpy[:, :2])).max() < 0.5
    # the odom frame is an arbitrary rigid transform of map at the start
    assert np.hypot(*v.drift_t[0, :2]) > 0.1
    # the jitter is small next to the drift, and the drift grows
    pos_err, yaw_err = sensors.vio_errors(tr, v)
    assert pos_err[:30].max() < 0.05 and pos_err[-1] > 0.1
    assert sim.plane_stats.created_spurious >= 1


def test_vio_drift_is_in_the_documented_ranges() -> None:
    b = buildings.corridor_loop()
    lap1, lap3, yaw3 = [], [], []
    for seed in range(6):
        tr = trajectory.generate(b, 3, trajectory.WalkParams(), scenario.model_rng(seed, "walk"))
        t = np.arange(int(tr.duration_s * 30) + 1) / 30.0
        truth = tr.at(t)
        v = sensors.vio_track(truth, sensors.VioParams(), scenario.model_rng(seed, "vio"))
        pos_err, yaw_err = sensors.vio_errors(truth, v)
        i1, i3 = (min(int(round(x * 30)), len(t) - 1) for x in (tr.lap_ends_s[0], tr.lap_ends_s[2]))
        lap1.append(pos_err[i1])
        lap3.append(pos_err[i3])
        yaw3.append(abs(math.degrees(yaw_err[i3])))
    # docs/simulator.md: ~2 m after one 107 m lap (10-90 %: 0.8-3.6 m), 15-29 deg of yaw
    # drift after three laps (median ~22 deg)
    assert all(0.1 < e < 6.0 for e in lap1) and 0.8 < float(np.median(lap1)) < 3.5
    assert all(e < 12.0 for e in lap3)
    assert all(12.0 < y < 35.0 for y in yaw3) and 17.0 < float(np.median(yaw3)) < 27.0


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path: Path) -> None:
    a = scenario.run("office", 3, tmp_path / "a", duration_s=6.0)
    b = scenario.run("office", 3, tmp_path / "b", duration_s=6.0)
    c = scenario.run("office", 4, tmp_path / "c", duration_s=6.0)
    ra, rb, rc = (_raw_stream(tmp_path / n / "input") for n in "abc")
    assert ra == rb
    assert a["message_counts"] == b["message_counts"]
    assert (tmp_path / "a" / "truth.csv").read_bytes() == (
        tmp_path / "b" / "truth.csv"
    ).read_bytes()
    by_topic = {t: [d for tt, _, d in rc if tt == t] for t in c["message_counts"]}
    for topic in ("/vio/odom", "/imu/data", "/imu/mag", "/camera/image/compressed"):
        assert [d for tt, _, d in ra if tt == topic] != by_topic[topic], topic


def test_a_shortened_run_is_a_prefix_of_the_full_one() -> None:
    s10 = scenario.simulate("office", 5, duration_s=10.0)
    s20 = scenario.simulate("office", 5, duration_s=20.0)
    n = len(s10.imu.t)
    assert np.array_equal(s10.imu.accel, s20.imu.accel[:n])
    k = len(s10.frame_t)
    assert np.array_equal(s10.vio.pos, s20.vio.pos[:k])
    assert s10.plane_msgs == s20.plane_msgs[: len(s10.plane_msgs)]


def test_sensor_streams_are_independent() -> None:
    """Changing one model's parameters leaves the other models' numbers unchanged."""
    import dataclasses

    base = scenario._SPECS["office"]
    spec2 = dataclasses.replace(base, mag=dataclasses.replace(base.mag, noise_ut=2.0))
    try:
        scenario._SPECS["_test"] = dataclasses.replace(spec2, name="_test")
        s1 = scenario.simulate("office", 9, duration_s=5.0)
        s2 = scenario.simulate("_test", 9, duration_s=5.0)
    finally:
        del scenario._SPECS["_test"]
    assert np.array_equal(s1.imu.gyro, s2.imu.gyro)
    assert np.array_equal(s1.vio.pos, s2.vio.pos)
    assert not np.array_equal(s1.mag.field_t, s2.mag.field_t)


def test_existing_output_and_failures_leave_no_trace(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "rec"
    scenario.run("office", 1, out, duration_s=3.0, images=False)
    before = (out / "truth.csv").read_bytes()
    with pytest.raises(ScenarioError, match="output exists"):
        scenario.run("office", 1, out, duration_s=3.0, images=False)

    def boom(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(scenario.msgs, "point_stamped", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        scenario.run("office", 2, out, overwrite=True, duration_s=3.0, images=False)
    assert (out / "truth.csv").read_bytes() == before  # the old recording is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]  # no temporary folders
    monkeypatch.undo()
    res = scenario.run("office", 2, out, overwrite=True, duration_s=3.0, images=False)
    assert (out / "truth.csv").read_bytes() != before
    assert "/camera/image/compressed" not in res["message_counts"]
    seen: list[float] = []
    scenario.run("office", 2, tmp_path / "p", duration_s=3.0, images=False, progress=seen.append)
    assert seen[0] == 0.0 and seen[-1] == 1.0 and seen == sorted(seen)


def test_plane_detector_grows_splits_and_restarts_after_drift() -> None:
    """One long wall walked along: one id grows; a VIO jump starts a new plane."""
    wall = np.array([[0.0, 1.5, 30.0, 1.5]])
    b = buildings.Building(
        name="t",
        description="t",
        walls=wall,
        markers=(),
        route=np.array([[0.0, 0.0], [30.0, 0.0]]),
        route_closed=False,
        checkpoint_s=np.array([0.0, 30.0]),
        clutter=np.zeros((0, 4)),
        clutter_labels=(),
        mag_sources=(),
        mag_texture=np.zeros((0, 6)),
        texture_seed=0,
    )
    p = sensors.PlaneParams(split_prob=0.0, p_observe=1.0, endpoint_sigma_m=0.0)
    det = sensors.PlaneDetector(b, np.zeros((0, 4)), np.zeros((0, 2)), p, np.random.default_rng(0))
    ids: list[set[int]] = []
    for k in range(120):
        x = 0.1 * k
        det.observe(
            0.1 * k,
            np.array([x, 0.0]),
            0.3,
            0.0 if x < 8 else 0.05,
            np.zeros(2) if x < 8 else np.array([0.0, 0.4]),
        )
        ids.append({u.pid for u in det.flush() if u.action == 0})
    first = set().union(*ids[:70])
    later = set().union(*ids[90:])
    assert len(first) == 1  # one plane, growing
    assert len(later) == 1 and later != first  # after the jump, a new one
    segs = [p_.segment() for p_ in det.planes.values()]
    assert len(segs) == 2
    assert det.stats.created_wall == 2 and det.stats.created_spurious == 0


# --------------------------------------------------------------------------- per-seed figures
def test_figure_draws_are_deterministic_bounded_and_differ_between_seeds() -> None:
    from indoorloc_core.sim import figures

    draws = [figures.draw(scenario.model_rng(s, "figures")) for s in range(40)]
    assert draws[3] == figures.draw(scenario.model_rng(3, "figures"))
    for d in draws:
        assert set(d) == {r.key for r in figures.RANGES}
        assert all(figures.in_range(k, v) for k, v in d.items()), d
    for k in draws[0]:
        vals = np.array([d[k] for d in draws])
        assert len(set(vals)) == len(vals), k  # every seed its own value
        r = figures.BY_KEY[k]
        lo = -r.hi if r.dist in ("signed", "symmetric") else r.lo
        span = r.hi - lo
        assert vals.max() - vals.min() > 0.5 * span, k  # the whole range is used
    z = np.abs([d["imu.gyro_bias_z_dps"] for d in draws])
    assert z.max() > 0.5 and z.min() < 0.1  # raw phone gyros: up to 1 deg/s, some small
    signs = np.sign([d["imu.gyro_bias_z_dps"] for d in draws])
    assert 0 < np.sum(signs > 0) < len(signs)


def test_drawn_figures_are_in_the_streams_and_in_scenario_json(tmp_path: Path) -> None:
    from indoorloc_core.sim import figures

    res = scenario.run("office", 4, tmp_path / "d", duration_s=6.0, images=False,
                       sensor_draws=True)
    info = json.loads((tmp_path / "d" / "scenario.json").read_text())
    want = figures.draw(scenario.model_rng(4, "figures"))
    got = info["figures"]["values"]
    assert info["figures"]["mode"] == "drawn" and info["options"]["sensor_draws"] is True
    assert res["figures"]["values"] == got
    assert set(got) == set(want)
    for k, v in want.items():
        assert got[k] == pytest.approx(v, rel=1e-5), k
    # the parameters written are the drawn ones
    assert info["parameters"]["planes"]["min_length_m"] == pytest.approx(
        want["planes.min_length_m"])
    # and the IMU carries them: gyro - (1 + scale) * true rate = the drawn bias (+ noise, rw)
    sim = scenario.simulate("office", 4, duration_s=6.0, sensor_draws=True)
    w_true = sim.traj.at(sim.imu.t).omega_b
    scale = np.array([want[f"imu.gyro_scale_{a}"] for a in "xyz"])
    bias = np.radians([want[f"imu.gyro_bias_{a}_dps"] for a in "xyz"])
    resid = sim.imu.gyro - (1.0 + scale) * w_true
    assert np.allclose(resid.mean(0), bias, atol=2e-4)
    assert sim.traj.params["pitch_mean_deg"] == pytest.approx(want["walk.pitch_mean_deg"])
    assert sim.vio.draws["scale_error"] == pytest.approx(want["vio.scale_error"])


def test_nominal_is_the_documented_fixed_figures(tmp_path: Path) -> None:
    """`sensor_draws=False` (the API default, `--nominal` on the command line) uses the
    parameter dataclasses' documented defaults and gives the same bytes as before."""
    from indoorloc_core import cli

    nominal = scenario.simulate("office", 6, duration_s=4.0)
    spec = nominal.spec
    assert spec.imu == sensors.ImuParams() and spec.vio == sensors.VioParams()
    assert spec.planes == sensors.PlaneParams() and spec.mag == sensors.MagParams()
    assert spec.walk == trajectory.WalkParams()
    assert nominal.building.markers == buildings.office().markers
    drawn = scenario.simulate("office", 6, duration_s=4.0, sensor_draws=True)
    assert not np.array_equal(drawn.imu.gyro, nominal.imu.gyro)
    # the nominal run's own figures, recorded under the same keys
    eff = scenario.effective_figures(nominal)
    assert eff["imu.gyro_bias_z_dps"] == pytest.approx(math.degrees(nominal.imu.gyro_bias0[2]),
                                                      rel=1e-5)
    assert eff["planes.min_length_m"] == sensors.PlaneParams().min_length_m
    # the command line draws unless --nominal; --nominal equals the API default byte for byte
    args = ["sim", "--scenario", "office", "--duration", "3", "--no-images", "--seed", "6"]
    assert cli.main([*args, "--nominal", "--out", str(tmp_path / "n")]) == 0
    assert cli.main([*args, "--out", str(tmp_path / "c")]) == 0
    scenario.run("office", 6, tmp_path / "a", duration_s=3.0, images=False)
    n, c, a = (_raw_stream(tmp_path / x / "input") for x in "nca")
    assert n == a and c != a
    modes = [json.loads((tmp_path / x / "scenario.json").read_text())["figures"]["mode"]
             for x in "nca"]
    assert modes == ["nominal", "drawn", "nominal"]


def test_drawn_tag_layout_stays_on_the_walls_and_adds_head_on_tags() -> None:
    from indoorloc_core.sim import figures

    b = buildings.corridor_loop()
    by_id = {m.id: m for m in b.markers}
    head_on = 0
    for seed in range(8):
        markers, info = figures.draw_tags(b, scenario.model_rng(seed, "tags"))
        again, _ = figures.draw_tags(b, scenario.model_rng(seed, "tags"))
        assert markers == again
        ids = [m.id for m in markers]
        assert len(ids) == len(set(ids)) and set(by_id) <= set(ids)
        for m in markers:
            c = np.array([m.x, m.y])
            assert _nearest_wall(b.walls, c[None])[0] < 0.01  # on a wall
            assert _nearest_wall(b.walls, (c + 1.0 * m.normal[:2])[None])[0] > 0.5
            if m.id in by_id:  # slid along its wall by at most 0.75 m, same facing
                o = by_id[m.id]
                assert math.hypot(m.x - o.x, m.y - o.y) <= 0.75 + 1e-9
                assert m.yaw_deg == o.yaw_deg and m.size_m == o.size_m
        pts = np.array([[m.x, m.y] for m in markers])
        gaps = np.linalg.norm(pts[:, None] - pts[None], axis=2) + 1e9 * np.eye(len(pts))
        new = [h["id"] for h in info["head_on"]]
        assert all(gaps[ids.index(i)].min() >= 1.0 for i in new)
        head_on += len(new)
        for h in info["head_on"]:
            m = markers[ids.index(h["id"])]
            assert 0.15 <= m.size_m <= 0.30 and h["leg_m"] >= 8.0
    assert head_on >= 3
    # the symmetric corridor keeps its (absent) markers even with draws
    sym = scenario.simulate("corridor_symmetric", 2, duration_s=2.0, sensor_draws=True)
    assert sym.building.markers == () and sym.tag_draws == {}


def test_magnetic_disturbance_scales_with_the_drawn_level() -> None:
    b = buildings.corridor_loop()
    pos = np.column_stack([np.linspace(1, 44, 50), np.full(50, 1.6), np.full(50, 1.4)])
    one = sensors.field_in_map(b, pos, sensors.MagParams())
    two = sensors.field_in_map(b, pos, sensors.MagParams(anomaly_scale=2.0))
    earth = sensors.earth_field(sensors.MagParams())
    assert np.allclose(two - earth, 2.0 * (one - earth), rtol=1e-9, atol=1e-15)
    assert np.abs(one - earth).max() > 1e-6
