"""The live plane set: MarkerArray semantics, malformed markers, line epochs, working set."""

import dataclasses
import math

import numpy as np
import pytest

from indoorloc_core import msgs
from plane_matcher.plane_set import (
    PlaneSet,
    WorkingSetConfig,
    plane_updates_from_markers,
    working_set,
)

T = 1_000_000_000


def mk(mid: int, seg=(0.0, 0.0, 2.0, 0.0), action: int = msgs.ACTION_ADD, ns: str = "planes",
       frame: str = "odom", types=msgs.ROSBAGS):
    return msgs.line_marker(T, frame, ns, mid, action, [seg] if seg is not None else [],
                            z=0.7, types=types)


def arr(*markers, types=msgs.ROSBAGS):
    return msgs.marker_array(list(markers), types)


def test_add_replaces_by_ns_and_id_delete_and_deleteall() -> None:
    ps = PlaneSet()
    ps.apply_message(arr(mk(1), mk(2, (0, 1, 0, 3)), mk(1, (5, 5, 6, 5), ns="other")), T, 0.0)
    assert len(ps) == 3 and ("planes", 1) in ps and ("other", 1) in ps
    ps.apply_message(arr(mk(1, (0, 0, 4, 0))), 2 * T, 1.0)  # grows: replaced
    assert ps.segment(("planes", 1)) == (0.0, 0.0, 4.0, 0.0)
    ps.apply_message(arr(mk(2, None, msgs.ACTION_DELETE), mk(9, None, msgs.ACTION_DELETE)), 3 * T,
                     2.0)
    assert len(ps) == 2 and ("planes", 2) not in ps  # deleting an unknown id is harmless
    # DELETEALL clears everything, later markers of the same message apply after it
    ps.apply_message(arr(mk(0, None, msgs.ACTION_DELETEALL), mk(7, (1, 1, 2, 2))), 4 * T, 3.0)
    assert list(ps.arrays()[0]) == [("planes", 7)]
    assert ps.dropped == 0


def test_malformed_markers_are_dropped_and_counted() -> None:
    bad_type = mk(1)
    bad_type.type = 4  # LINE_STRIP
    three = mk(2)
    three.points = list(three.points) + [msgs.point((1, 1, 0))]
    nan = mk(3, (0.0, math.nan, 1.0, 0.0))
    zero = mk(4, (1.0, 1.0, 1.0, 1.0))
    unknown_action = mk(5, action=1)
    foreign = mk(6, frame="map")
    good = mk(7)
    ups, drops = plane_updates_from_markers(
        arr(bad_type, three, nan, zero, unknown_action, foreign, good))
    assert [u.key for u in ups] == [("planes", 7)]
    assert drops == {"type": 1, "points": 1, "nan": 1, "degenerate": 1, "action": 1, "frame": 1}
    ps = PlaneSet()
    ps.apply_message(arr(mk(1), nan), T, 0.0)
    ps.apply_message(arr(mk(1, (0.0, math.inf, 1.0, 0.0))), T, 0.0)  # a bad update...
    assert ps.segment(("planes", 1)) == (0.0, 0.0, 2.0, 0.0)  # ... never removes a good plane
    assert ps.dropped == 2 and ps.drops == {"nan": 2}


def test_z_is_ignored_and_a_marker_pose_is_applied() -> None:
    m = mk(1, (1.0, 0.0, 3.0, 0.0))
    m.pose = msgs.pose((10.0, 0.0, 5.0), (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)))
    ups, drops = plane_updates_from_markers(arr(m))
    assert not drops
    assert ups[0].segment == pytest.approx((10.0, 1.0, 10.0, 3.0))


def test_both_message_flavours_parse_alike() -> None:
    ups_b, _ = plane_updates_from_markers(arr(mk(3, (0, 0, 1, 1))))
    ups_r, _ = plane_updates_from_markers(arr(mk(3, (0, 0, 1, 1), types=msgs.RCLPY),
                                              types=msgs.RCLPY))
    assert ups_b == ups_r


def test_growth_keeps_the_line_epoch_a_moved_line_renews_it() -> None:
    ps = PlaneSet()
    ps.apply_message(arr(mk(1, (0, 0, 2, 0))), T, 10.0)
    ps.apply_message(arr(mk(1, (0, 0.005, 5, 0.005))), 2 * T, 14.0)  # grows along its line
    assert ps.arrays()[2][0] == 10.0
    ps.apply_message(arr(mk(1, (0, 0.2, 5, 0.2))), 3 * T, 20.0)  # moved 0.2 m sideways
    assert ps.arrays()[2][0] == 20.0
    ps.apply_message(arr(mk(1, (0, 0.2, 5, 0.4))), 4 * T, 25.0)  # turned by 2.3 deg
    assert ps.arrays()[2][0] == 25.0


def test_working_set_selects_near_recent_planes_with_age_noise() -> None:
    ps = PlaneSet()
    ps.apply_message(arr(mk(1, (0, 1, 4, 1)), mk(2, (50, 0, 52, 0)), mk(3, (0, -1, 0.2, -1))), T,
                     0.0)
    ps.apply_message(arr(mk(4, (0, 2, 3, 2))), 2 * T, 30.0)
    cfg = WorkingSetConfig(radius_m=10.0, min_length_m=0.3, max_path_m=50.0, noise_m=0.05,
                           drift_per_m=0.02)
    d = working_set(ps, np.array([1.0, 0.0]), 40.0, cfg)
    assert set(d.keys) == {("planes", 1), ("planes", 4)}  # far and too short left out
    sig = dict(zip(d.keys, d.sigma_m))
    assert sig[("planes", 1)] == pytest.approx(math.hypot(0.05, 0.02 * 40.0))
    assert sig[("planes", 4)] == pytest.approx(math.hypot(0.05, 0.02 * 10.0))
    assert working_set(ps, np.array([1.0, 0.0]), 75.0, cfg).keys == (("planes", 4),)


def test_a_reobserved_plane_stays_in_the_working_set_as_partly_fresh() -> None:
    """A wall registered on the first lap and extended along its line on the second (the
    detector re-associated it through the current pose): its line epoch stays, but it
    counts as no older than `reobserved_age_m` plus the metres walked since, for its noise
    and for `max_path_m`; a plane not seen again ages and leaves the working set."""
    ps = PlaneSet()
    ps.apply_message(arr(mk(1, (0, 1, 4, 1)), mk(2, (0, -1, 4, -1))), T, 0.0)
    ps.apply_message(arr(mk(1, (0, 1.005, 6, 1.005))), 2 * T, 100.0)  # grown on lap 2
    assert ps.arrays()[2][0] == 0.0  # the line did not move: the epoch stays
    cfg = WorkingSetConfig(radius_m=10.0, max_path_m=50.0, noise_m=0.05, drift_per_m=0.02,
                           reobserved_age_m=5.0)
    d = working_set(ps, np.array([1.0, 0.0]), 103.0, cfg)
    assert d.keys == (("planes", 1),)  # plane 2 (age 103 m) is left out
    assert d.sigma_m[0] == pytest.approx(math.hypot(0.05, 0.02 * (5.0 + 3.0)))
    assert d.drift_m[0] == pytest.approx(0.02 * 8.0)
    # with re-observation not counted, the first-lap plane is thrown away
    off = dataclasses.replace(cfg, reobserved_age_m=math.inf)
    assert working_set(ps, np.array([1.0, 0.0]), 103.0, off).m == 0
    # a fresh epoch is never made older by the cap
    ps.apply_message(arr(mk(3, (0, 2, 4, 2))), 3 * T, 102.0)
    d = working_set(ps, np.array([1.0, 0.0]), 103.0, cfg)
    assert dict(zip(d.keys, d.sigma_m))[("planes", 3)] == pytest.approx(math.hypot(0.05, 0.02))
