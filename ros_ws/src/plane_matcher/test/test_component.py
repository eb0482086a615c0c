"""The component: message adapters on hand-built messages of both flavours, the outputs
it publishes, malformed input, and the parameters file."""

import math
from pathlib import Path

import numpy as np
import pytest

from indoorloc_core import msgs
from indoorloc_core.component import ParameterError
from indoorloc_core.geometry import quat_from_yaw, yaw_from_quat
from plane_matcher import synthetic as syn
from plane_matcher.component import (
    FIX_TOPIC,
    PARAMS,
    PlaneMatcherComponent,
    odom_to_pose2d,
    segments_from_markers,
)
from plane_matcher.segments import Sim2

T0 = 1_700_000_000_000_000_000
FLAVOURS = [msgs.ROSBAGS, msgs.RCLPY]


def _odom(ns: int, x: float, y: float, yaw: float, types=msgs.ROSBAGS):
    return msgs.odometry(ns, "odom", "base_link", (x, y, 1.3), quat_from_yaw(yaw),
                         np.eye(6) * 1e-4, types=types)


@pytest.mark.parametrize("types", FLAVOURS, ids=["rosbags", "rclpy"])
def test_odom_to_pose2d(types) -> None:
    p = odom_to_pose2d(_odom(T0 + 5, 1.5, -2.0, 0.7, types))
    assert p is not None and p.stamp_ns == T0 + 5
    assert (p.x, p.y, p.z, p.yaw_rad) == pytest.approx((1.5, -2.0, 1.3, 0.7))
    bad = _odom(T0, math.nan, 0.0, 0.0, types)
    assert odom_to_pose2d(bad) is None
    zero_q = _odom(T0, 0.0, 0.0, 0.0, types)
    zero_q.pose.pose.orientation = msgs.quaternion((0, 0, 0, 0), types)
    assert odom_to_pose2d(zero_q) is None


@pytest.mark.parametrize("types", FLAVOURS, ids=["rosbags", "rclpy"])
def test_segments_from_markers(types) -> None:
    walls = [[0.0, 0.0, 5.0, 0.0], [5.0, 0.0, 5.0, 3.0]]
    good = msgs.line_marker(T0, "map", "walls", 0, msgs.ACTION_ADD, walls, types=types)
    nan = msgs.line_marker(T0, "map", "walls", 1, msgs.ACTION_ADD, [[0, 0, math.nan, 1]],
                           types=types)
    cube = msgs.line_marker(T0, "map", "x", 2, msgs.ACTION_ADD, [[0, 0, 1, 1]], types=types)
    cube.type = 1
    segs, dropped = segments_from_markers(msgs.marker_array([good, nan, cube], types))
    assert segs.tolist() == walls and dropped == 2


def _walk_messages(types=msgs.ROSBAGS, seed: int = 0):
    walls, route = syn.corridor_floor()
    walk = syn.Walk(walls, route, np.random.default_rng(seed), Sim2(1.0, 1.2, 5.0, -3.0))
    out = [(0, "/map/planes", msgs.marker_array(
        [msgs.line_marker(0, "map", "walls", 0, 0, walls.tolist(), types=types)], types))]
    pi = 0
    for k, t in enumerate(walk.t_s):
        ns = T0 + int(round(t * 1e9))
        o = walk.odom[k]
        out.append((ns, "/vio/odom", _odom(ns, o[0], o[1], o[2], types)))
        if pi < len(walk.planes) and walk.planes[pi][0] == k:
            mks = [msgs.line_marker(ns, "odom", "planes", wid, 0, [seg], types=types)
                   for wid, seg in walk.planes[pi][1]]
            out.append((ns, "/vio/planes", msgs.marker_array(mks, types)))
            pi += 1
    return walk, out


@pytest.mark.parametrize("types", FLAVOURS, ids=["rosbags", "rclpy"])
def test_the_component_publishes_fixes_and_corrections(types) -> None:
    walk, feed = _walk_messages(types)
    comp = PlaneMatcherComponent({}, types)
    fixes, corr = [], []
    truth = {T0 + int(round(t * 1e9)): walk.truth[k] for k, t in enumerate(walk.t_s)}
    odom = {T0 + int(round(t * 1e9)): walk.odom[k] for k, t in enumerate(walk.t_s)}
    for ns, topic, msg in feed:
        for out in comp.handle(topic, ns, msg):
            (fixes if out.topic == FIX_TOPIC else corr).append(out.msg)
    assert len(fixes) > 50 and len(corr) >= len(fixes)
    for f in fixes:
        ns = msgs.stamp_to_ns(f.header.stamp)
        assert f.header.frame_id == "map" and ns in truth  # at the VIO stamp used
        p = f.pose.pose.position
        assert math.hypot(p.x - truth[ns][0], p.y - truth[ns][1]) < 0.15
        q = f.pose.pose.orientation
        yaw = yaw_from_quat(q.x, q.y, q.z, q.w)
        assert abs(math.remainder(yaw - truth[ns][2], 2 * math.pi)) < math.radians(2.0)
        cov = np.asarray(f.pose.covariance, dtype=float).reshape(6, 6)
        assert np.isfinite(cov).all() and np.allclose(cov, cov.T)
        assert 0 < cov[0, 0] < 0.05 and 0 < cov[5, 5] < 0.01 and cov[2, 2] >= 1e3
        assert np.all(np.linalg.eigvalsh(cov) > 0)
    for c in corr:
        assert c.header.frame_id == "map" and c.child_frame_id == "odom"
        ns = msgs.stamp_to_ns(c.header.stamp)
        tr, r = c.transform.translation, c.transform.rotation
        t_mo = Sim2(1.0, yaw_from_quat(r.x, r.y, r.z, r.w), tr.x, tr.y)
        assert abs(r.x) < 1e-12 and abs(r.y) < 1e-12 and tr.z == 0.0  # yaw only
        dev = t_mo.apply(odom[ns][None, :2])[0]  # VIO corrected by the transform
        assert math.hypot(*(dev - truth[ns][:2])) < 0.15
    assert comp.counters.emitted[FIX_TOPIC] == len(fixes)


def test_the_fixes_do_not_depend_on_which_of_planes_and_pose_comes_first() -> None:
    """Live, the planes of a frame may reach the node before its VIO pose: the planes then
    wait for the pose (`wait_for`), and the fixes are those of the recording's order."""
    _, feed = _walk_messages()
    swapped = list(feed)
    for i in range(len(swapped) - 1):
        if swapped[i + 1][1] == "/vio/planes" and swapped[i][0] == swapped[i + 1][0]:
            swapped[i], swapped[i + 1] = swapped[i + 1], swapped[i]
    assert swapped != feed
    runs = []
    for order in (feed, swapped):
        comp = PlaneMatcherComponent({})
        outs = [o for ns, topic, msg in order for o in comp.receive(topic, ns, msg)]
        outs += comp.release_held()
        runs.append([(o.topic, msgs.stamp_to_ns(o.msg.header.stamp),
                      o.msg.pose.pose.position.x) for o in outs if o.topic == FIX_TOPIC])
    assert len(runs[0]) > 50 and runs[0] == runs[1]


def test_malformed_input_is_dropped_and_counted_never_published() -> None:
    walk, feed = _walk_messages()
    comp = PlaneMatcherComponent({})
    bad_odom = _odom(T0, math.nan, 0, 0)
    junk = msgs.line_marker(T0, "odom", "planes", 999, 0, [[0, 0, math.nan, 1]])
    three = msgs.line_marker(T0, "odom", "planes", 998, 0, [[0, 0, 1, 1], [1, 1, 2, 2]])
    n = 0
    for ns, topic, msg in feed:
        if topic == "/vio/planes":
            n += 1
            if n % 3 == 0:
                msg.markers.extend([junk, three])
        outs = comp.handle(topic, ns, msg)
        outs += comp.handle("/vio/odom", ns, bad_odom)
        outs += comp.handle("/vio/planes", ns, object())  # not a message at all
        for out in outs:
            m = out.msg
            vals = ([m.pose.pose.position.x, m.pose.pose.position.y, *m.pose.covariance]
                    if out.topic == FIX_TOPIC else
                    [m.transform.translation.x, m.transform.translation.y])
            assert all(math.isfinite(float(v)) for v in vals)
    assert comp.counters.dropped["/vio/odom"] > 100
    assert set(comp.planes.drops) == {"nan", "points", "malformed"}
    assert comp.planes.drops["nan"] == comp.planes.drops["points"] == n // 3
    assert comp.planes.drops["malformed"] == len(feed)
    assert comp.counters.emitted[FIX_TOPIC] > 50
    assert any("dropped" in n for n in comp.notices)


def test_without_a_map_it_waits_and_says_so_once() -> None:
    _, feed = _walk_messages()
    comp = PlaneMatcherComponent({})
    outs = [o for ns, topic, msg in feed[1:200] for o in comp.handle(topic, ns, msg)]
    assert outs == [] and sum("waiting for /map/planes" in n for n in comp.notices) == 1


def test_a_republished_identical_map_keeps_the_lock() -> None:
    _, feed = _walk_messages()
    comp = PlaneMatcherComponent({})
    for ns, topic, msg in feed[:300]:
        comp.handle(topic, ns, msg)
    assert comp.tracker.state == "tracking"
    comp.handle("/map/planes", feed[300][0], feed[0][2])
    assert comp.tracker.state == "tracking"


def test_planes_are_timed_by_their_markers_not_by_arrival() -> None:
    # live, a MarkerArray has no header: the shell hands over the arrival time (another
    # clock); the markers' own stamps are the measurement time
    _, feed = _walk_messages()
    comp = PlaneMatcherComponent({})
    fixes = 0
    for ns, topic, msg in feed:
        arrival = ns + 123 * 10**9 if topic == "/vio/planes" else ns
        fixes += sum(o.topic == FIX_TOPIC for o in comp.handle(topic, arrival, msg))
    assert fixes > 50


def test_parameters_are_checked() -> None:
    with pytest.raises(ParameterError, match="transform_model"):
        PlaneMatcherComponent({"transform_model": "affine"})
    with pytest.raises(ParameterError, match="below"):
        PlaneMatcherComponent({"min_pair_angle_deg": 5.0})
    with pytest.raises(ParameterError, match="unknown"):
        PlaneMatcherComponent({"no_such_parameter": 1})
    comp = PlaneMatcherComponent({"transform_model": "similarity"})
    assert comp.cfg.match.dof == 4


def test_the_yaml_documents_every_parameter_with_its_default() -> None:
    from indoorloc_core.testing import yaml_problems

    path = Path(__file__).resolve().parents[1] / "config" / "plane_matcher.yaml"
    assert yaml_problems(path, "plane_matcher", PARAMS) == []
    for p in PARAMS:
        assert p.description and p.read_only


def _straight_corridor() -> np.ndarray:
    """A straight corridor 2.4 m wide along x, 60 m long: an end wall, a door niche on each
    side near the start (cross walls to lock on), then walls in collinear pieces of 4-7 m
    without gaps (one chain each side), so that past the niches nothing fixes the position
    along it."""
    rng = np.random.default_rng(7)
    segs = [(0.0, 0.0, 0.0, 2.4), (0.0, 0.0, 3.0, 0.0), (0.0, 2.4, 6.0, 2.4)]
    segs += [(3.0, 0.0, 3.0, -0.6), (3.0, -0.6, 4.2, -0.6), (4.2, -0.6, 4.2, 0.0)]
    segs += [(6.0, 2.4, 6.0, 3.2), (6.0, 3.2, 7.5, 3.2), (7.5, 3.2, 7.5, 2.4)]
    for y, x in ((0.0, 4.2), (2.4, 7.5)):
        while x < 60.0:
            step = float(rng.uniform(4.0, 7.0))
            segs.append((x, y, min(x + step, 60.0), y))
            x += step
    return np.asarray(segs, dtype=np.float64)


def _walk_feed(walls: np.ndarray, walk: syn.Walk) -> list:
    out = [(0, "/map/planes", msgs.marker_array(
        [msgs.line_marker(0, "map", "walls", 0, 0, walls.tolist())]))]
    pi = 0
    for k, t in enumerate(walk.t_s):
        ns = T0 + int(round(t * 1e9))
        o = walk.odom[k]
        out.append((ns, "/vio/odom", _odom(ns, o[0], o[1], o[2])))
        if pi < len(walk.planes) and walk.planes[pi][0] == k:
            mks = [msgs.line_marker(ns, "odom", "planes", wid, 0, [seg])
                   for wid, seg in walk.planes[pi][1]]
            out.append((ns, "/vio/planes", msgs.marker_array(mks)))
            pi += 1
    return out


@pytest.mark.parametrize("stale", [True, False], ids=["stale_cov", "match_cov_only"])
def test_the_along_corridor_sigma_grows_with_the_distance_since_a_fresh_cross_wall(
        stale: bool) -> None:
    """Past the last cross walls only the parallel walls are fresh: they hold the position
    across the corridor, while along it VIO drift (2 cm/m here, correlated) accumulates
    linearly. The fixes' sigma along the corridor grows at the measured drift rate and
    covers the along error (`StaleDirections`); the match's own covariance alone (old
    planes' drift, the prior's random walk) levels off far below it."""
    walls = _straight_corridor()
    walk = syn.Walk(walls, np.array([[1.5, 1.2], [50.0, 1.2]]), np.random.default_rng(1),
                    Sim2(1.0, 0.7, 4.0, -2.0), drift_per_m=0.02)
    comp = PlaneMatcherComponent({"stale_drift_cov": stale})
    truth = {T0 + int(round(t * 1e9)): walk.truth[k] for k, t in enumerate(walk.t_s)}
    rows = []  # truth x, along error, across error, along sigma, across sigma
    for ns, topic, msg in _walk_feed(walls, walk):
        for out in comp.handle(topic, ns, msg):
            if out.topic == FIX_TOPIC:
                t = truth[msgs.stamp_to_ns(out.msg.header.stamp)]
                c = np.asarray(out.msg.pose.covariance, dtype=float).reshape(6, 6)
                p = out.msg.pose.pose.position
                rows.append((t[0], p.x - t[0], p.y - t[1], math.sqrt(c[0, 0]),
                             math.sqrt(c[1, 1])))
    r = np.asarray(rows)
    assert len(r) > 60 and r[:, 0].max() > 45.0  # tracked to the end of the walk
    assert np.abs(r[:, 2]).max() < 0.05 and r[:, 4].max() < 0.05  # across: held fresh
    rate = comp.drift.rate_per_m
    assert 0.01 < rate < 0.04  # the drift rate the matcher measured
    mid, end = r[np.argmin(np.abs(r[:, 0] - 32.0))], r[-1]
    assert abs(end[1]) > 0.4  # the along error has grown with the distance walked
    growth = (end[3] - mid[3]) / (end[0] - mid[0])
    if stale:  # linear, at the measured (2-D) rate
        assert growth == pytest.approx(math.sqrt(2.0) * rate, rel=0.3)
        assert np.all(np.abs(r[:, 1]) < 3.0 * r[:, 3])  # and it covers the along error
    else:
        assert growth < 0.5 * rate and abs(end[1]) > 2.0 * end[3]  # the old: overconfident


def test_a_vio_reset_forgets_the_lost_locks_memory() -> None:
    """A VIO step longer than a walk can make is a reset: the lost lock's memory, carried
    in the old odom frame, is dropped; ordinary steps keep it."""
    from plane_matcher.tracker import _Estimate

    comp = PlaneMatcherComponent()
    comp.handle("/vio/odom", T0, _odom(T0, 0.0, 0.0, 0.0))
    comp.tracker.memory = _Estimate(np.zeros(4), np.eye(4) * 0.01, np.zeros(2), 0.0, 0.0)
    comp.handle("/vio/odom", T0 + 10**8, _odom(T0 + 10**8, 0.1, 0.0, 0.0))
    assert comp.tracker.memory is not None
    comp.handle("/vio/odom", T0 + 2 * 10**8, _odom(T0 + 2 * 10**8, 20.0, 0.0, 0.0))
    assert comp.tracker.memory is None
