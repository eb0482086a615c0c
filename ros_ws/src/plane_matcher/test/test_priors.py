"""Outside priors through the component: /pdr/odom and /marker_locator/fix choose the twin of
a building symmetric under a half turn; stale, NaN or misframed priors are ignored; the
offline graph routes both topics; and /pdr/odom does not depend on the plane fixes (so
using it is not a loop)."""

import math

import numpy as np
import pytest

from indoorloc_core import msgs
from indoorloc_core.geometry import quat_from_yaw
from plane_matcher import synthetic as syn
from plane_matcher.component import (
    FIX_TOPIC,
    MARKER_FIX_TOPIC,
    PDR_TOPIC,
    PlaneMatcherComponent,
    outside_pose_from_fix,
    pdr_heading_from_odom,
)
from plane_matcher.segments import Sim2

T0 = 1_700_000_000_000_000_000
S = 1_000_000_000


def _pdr(ns: int, yaw: float, yaw_var: float = 0.01, stamp_ns: int | None = None):
    cov = np.diag([1.0, 1.0, 0.01, 0.01, 0.01, yaw_var])
    return msgs.odometry(ns if stamp_ns is None else stamp_ns, "pdr_odom", "base_link",
                         (3.0, -2.0, 0.0), quat_from_yaw(yaw), cov)


def _marker_fix(ns: int, x: float, y: float, yaw: float, frame: str = "map",
                pos_var: float = 0.09):
    cov = np.diag([pos_var, pos_var, 0.1, 1e6, 1e6, math.radians(5.0) ** 2])
    return msgs.pose_with_covariance_stamped(ns, frame, (x, y, 1.4), quat_from_yaw(yaw), cov)


def _feed(walk: syn.Walk, walls, outside=None, n_planes: int | None = None):
    """The walk's messages in stamp order; `outside(k, ns)`: extra (topic, msg) at VIO
    frame k."""
    out = [(T0, "/map/planes", msgs.marker_array(
        [msgs.line_marker(T0, "map", "walls", 0, 0, walls.tolist())]))]
    pi = 0
    planes = walk.planes[:n_planes] if n_planes is not None else walk.planes
    for k, t in enumerate(walk.t_s):
        if pi >= len(planes):
            break
        ns = T0 + S + int(round(t * 1e9))
        o = walk.odom[k]
        out.append((ns, "/vio/odom", msgs.odometry(ns, "odom", "base_link", (o[0], o[1], 1.3),
                                                   quat_from_yaw(o[2]), np.eye(6) * 1e-4)))
        if outside is not None and k % 3 == 0:
            out += [(ns, topic, m) for topic, m in outside(k, ns)]
        if planes[pi][0] == k:
            mks = [msgs.line_marker(ns, "odom", "planes", wid, 0, [seg])
                   for wid, seg in planes[pi][1]]
            out.append((ns, "/vio/planes", msgs.marker_array(mks)))
            pi += 1
    return out


def _run(params, walk, walls, outside=None, n_planes=None):
    comp = PlaneMatcherComponent(params)
    truth = {T0 + S + int(round(t * 1e9)): walk.truth[k] for k, t in enumerate(walk.t_s)}
    errs = []
    for ns, topic, msg in _feed(walk, walls, outside, n_planes):
        for o in comp.receive(topic, ns, msg):
            if o.topic == FIX_TOPIC:
                p = o.msg.pose.pose.position
                tr = truth[msgs.stamp_to_ns(o.msg.header.stamp)]
                errs.append(math.hypot(p.x - tr[0], p.y - tr[1]))
    return comp, errs


@pytest.fixture(scope="module")
def twin_walk():
    walls, route, twin = syn.symmetric_floor()
    rng = np.random.default_rng(5)
    walk = syn.Walk(walls, route, rng, Sim2(1.0, 2.0, 40.0, -12.0))
    return walk, walls


def test_pdr_heading_picks_the_right_twin_through_the_component(twin_walk) -> None:
    walk, walls = twin_walk
    # pdr_odom is turned: its x axis (magnetic east) points 90 deg from the map's x; the
    # heading is also 15 deg off
    def pdr(k, ns):
        return [(PDR_TOPIC, _pdr(ns, walk.truth[k, 2] - math.radians(90.0 - 15.0)))]

    comp, errs = _run({"pdr_yaw_offset_deg": 90.0}, walk, walls, pdr)
    assert len(errs) > 20 and max(errs) < 0.2
    assert comp.counters.received[PDR_TOPIC] > 0
    assert any(r.prior_ruled_out > 0 and r.prior_sources == (PDR_TOPIC,)
               for r in comp.records)
    # the same walk without the prior, with the prior switched off, or with an offset that
    # turns the heading 90 deg from both twins: no fix (the first 30 updates)
    for params, feed in (({}, None), ({"prior_pdr_heading": False}, pdr),
                         ({"pdr_yaw_offset_deg": -15.0}, pdr)):
        comp, errs = _run(params, walk, walls, feed, n_planes=30)
        assert errs == [] and sum(r.status == "ambiguous" for r in comp.records) > 20


def test_marker_fixes_pick_the_right_twin_through_the_component(twin_walk) -> None:
    walk, walls = twin_walk

    def fix(k, ns):
        return [(MARKER_FIX_TOPIC, _marker_fix(ns, walk.truth[k, 0] + 0.6,
                                               walk.truth[k, 1] - 0.4, walk.truth[k, 2]))]

    comp, errs = _run({}, walk, walls, fix)
    assert len(errs) > 20 and max(errs) < 0.2
    assert any(r.prior_sources == (MARKER_FIX_TOPIC,) for r in comp.records)


def test_stale_nan_and_misframed_priors_are_ignored(twin_walk) -> None:
    walk, walls = twin_walk
    good = lambda k: walk.truth[k, 2]  # noqa: E731
    stale = lambda k, ns: [(PDR_TOPIC, _pdr(ns, good(k), stamp_ns=ns - 6 * S))]  # noqa: E731

    def nan(k, ns):
        bad_q = _pdr(ns, good(k))
        bad_q.pose.pose.orientation = msgs.quaternion((0.0, 0.0, math.nan, 1.0))
        bad_cov = _marker_fix(ns, walk.truth[k, 0], walk.truth[k, 1], good(k), pos_var=math.nan)
        return [(PDR_TOPIC, bad_q), (MARKER_FIX_TOPIC, bad_cov)]

    def frame(k, ns):
        return [(MARKER_FIX_TOPIC, _marker_fix(ns, walk.truth[k, 0], walk.truth[k, 1], good(k),
                                               frame="odom"))]

    for feed in (stale, nan, frame):
        comp, errs = _run({}, walk, walls, feed, n_planes=30)
        assert errs == []
        assert not any(r.prior_sources for r in comp.records)
    assert comp.counters.dropped[MARKER_FIX_TOPIC] > 0
    comp, _ = _run({}, walk, walls, nan, n_planes=3)
    assert comp.counters.dropped[PDR_TOPIC] > 0 and comp.counters.dropped[MARKER_FIX_TOPIC] > 0


def test_prior_adapters() -> None:
    h = pdr_heading_from_odom(_pdr(T0, 0.3, yaw_var=0.04), math.radians(-3.5))
    assert h is not None and h.stamp_ns == T0
    assert h.yaw_rad == pytest.approx(0.3 - math.radians(3.5)) and h.yaw_var == pytest.approx(0.04)
    f = outside_pose_from_fix(_marker_fix(T0, 4.0, 5.0, 1.0))
    assert f is not None and f.xy == (4.0, 5.0) and f.yaw_rad == pytest.approx(1.0)
    assert np.allclose(f.xy_cov, np.eye(2) * 0.09)
    no_yaw = _marker_fix(T0, 4.0, 5.0, 1.0)
    cov = np.asarray(no_yaw.pose.covariance, dtype=float)
    cov[35] = 1e6  # yaw unknown: position only
    no_yaw.pose.covariance = cov
    f = outside_pose_from_fix(no_yaw)
    assert f is not None and f.yaw_rad is None


def test_the_offline_graph_routes_both_priors_to_the_plane_matcher() -> None:
    from indoorloc_core.graph import build_components
    from indoorloc_core.offline import Router

    router = Router(build_components({}))
    for topic, producer in ((PDR_TOPIC, "pdr_fusion"), (MARKER_FIX_TOPIC, "marker_locator")):
        assert "plane_matcher" in [c.name for c in router.subscribers[topic]]
        assert [c.name for c in router.components if topic in c.outputs] == [producer]
    assert "/localization/odom" not in PlaneMatcherComponent.inputs  # made from plane fixes


def test_pdr_odom_does_not_depend_on_plane_fixes() -> None:
    """What makes /pdr/odom a prior and not a loop: pdr_fusion's dead reckoning publishes
    the same /pdr/odom whether plane fixes arrive or not."""
    pytest.importorskip("pdr_fusion")
    from pdr_fusion.component import PdrFusionComponent

    def run(with_fixes: bool):
        comp = PdrFusionComponent({})
        out = []
        rate = 0.2  # rad/s about z: a turning, level device
        b_n = np.array([0.0, 20e-6, -45e-6])  # the earth field, map frame (north, down)
        for i in range(1500):  # 15 s at 100 Hz
            ns = T0 + i * 10_000_000
            t = i / 100.0
            yaw = rate * t
            step = 0.8 * math.sin(2 * math.pi * 1.8 * t)  # walking bounce
            outs = comp.receive("/imu/data", ns, msgs.imu(
                ns, "base_link", (0.0, 0.0, 9.81 + step), (0.0, 0.0, rate), np.eye(3) * 1e-3,
                np.eye(3) * 1e-5))
            if i % 2 == 0:
                c, s = math.cos(yaw), math.sin(yaw)
                f = (c * b_n[0] + s * b_n[1], -s * b_n[0] + c * b_n[1], b_n[2])
                outs += comp.receive("/imu/mag", ns, msgs.magnetic_field(
                    ns, "base_link", f, np.eye(3) * 1e-12))
            if with_fixes and i % 100 == 50:
                outs += comp.receive("/plane_matcher/fix", ns, _marker_fix(ns, 5.0, 7.0, 2.0))
            if i % 10 == 0:
                outs += comp.tick(ns)
            out += [o.msg for o in outs if o.topic == PDR_TOPIC]
        return out

    a, b = run(False), run(True)
    assert len(a) > 20 and len(a) == len(b)
    for ma, mb in zip(a, b):
        assert ma.header.stamp == mb.header.stamp
        assert ma.pose.pose == mb.pose.pose
        assert np.array_equal(np.asarray(ma.pose.covariance), np.asarray(mb.pose.covariance))
