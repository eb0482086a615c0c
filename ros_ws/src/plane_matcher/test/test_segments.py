"""Segment geometry and the 2D similarity (plane_matcher.segments), against hand-worked
values and a second computation where one exists."""

import math

import numpy as np
import pytest

from plane_matcher import segments as sg
from plane_matcher.segments import Sim2


def test_line_angles_are_undirected_and_wrapped() -> None:
    s = np.array([[0, 0, 1, 1], [1, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 2]], dtype=float)
    assert sg.line_angles(s) == pytest.approx([math.pi / 4, math.pi / 4, 0.0, math.pi / 2])
    # 179 deg and 1 deg lines are 2 deg apart, the signed difference is wrapped to [-90, 90)
    d = sg.line_angle_diff(math.radians(179.0), math.radians(1.0))
    assert math.degrees(float(d)) == pytest.approx(-2.0)


def test_intersection_distances_and_overlap() -> None:
    x, ok = sg.line_intersections(np.array([[0.0, 1.0]]), np.array([[1.0, 0.0]]),
                                  np.array([[3.0, -5.0]]), np.array([[0.0, 1.0]]))
    assert ok[0] and x[0] == pytest.approx([3.0, 1.0])
    _, ok = sg.line_intersections(np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]]),
                                  np.array([[0.0, 1.0]]), np.array([[1.0, 0.0]]))
    assert not ok[0]
    a = np.array([[0, 0, 4, 0], [0, 0, 4, 0]], dtype=float)
    b = np.array([[5, 1, 5, 3], [2, -1, 2, 1]], dtype=float)  # apart / crossing
    assert sg.segment_distances(a, b) == pytest.approx([math.hypot(1, 1), 0.0])
    assert sg.max_endpoint_distances(a[:1], b[:1]) == pytest.approx([math.hypot(5, 3)])
    det = np.array([[1, 0.1, 3, 0.1], [3, 0, 5, 0], [5, 0, 6, 0]], dtype=float)
    model = np.array([[0, 0, 4, 0]] * 3, dtype=float)
    assert sg.overlap_fractions(det, model) == pytest.approx([1.0, 0.5, 0.0])
    assert sg.overlap_fractions(det, model, extent_tol_m=2.0)[2] == pytest.approx(1.0)


def test_sim2_compose_inverse_and_anchored_parameters() -> None:
    t = Sim2(1.2, 0.7, 3.0, -2.0)
    p = np.array([[1.0, 2.0], [-4.0, 0.5]])
    r = np.array([[math.cos(0.7), -math.sin(0.7)], [math.sin(0.7), math.cos(0.7)]])
    assert t.apply(p) == pytest.approx(1.2 * p @ r.T + [3.0, -2.0])  # p' = s R p + t
    assert t.inverse().apply(t.apply(p)) == pytest.approx(p)
    u = Sim2(0.9, -1.1, 0.5, 4.0)
    assert t.compose(u).apply(p) == pytest.approx(t.apply(u.apply(p)))
    a = np.array([10.0, -3.0])
    x = t.to_anchored(a)
    assert x[:2] == pytest.approx(t.apply(a[None])[0])
    back = Sim2.from_anchored(x, a)
    assert back.apply(p) == pytest.approx(t.apply(p))
    rig = t.rigid_at(a)
    assert rig.scale == 1.0 and rig.apply(a[None]) == pytest.approx(t.apply(a[None]))


def test_as_segments_rejects_bad_shapes() -> None:
    assert sg.as_segments([1, 2, 3, 4]).shape == (1, 4)
    with pytest.raises(ValueError, match=r"shape \(N, 4\)"):
        sg.as_segments(np.zeros((3, 3)))


def test_anchored_offset_is_the_transform_of_the_point_minus_the_anchor_image() -> None:
    """One hypothesis and a stack of them, against Sim2.from_anchored(x, a).apply(p) - c and
    a hand computation of e^ls R(yaw) (p - a)."""
    from plane_matcher.segments import anchored_offset

    a, p = np.array([2.0, -1.0]), np.array([5.0, 3.0])
    xs = np.array([[1.0, 2.0, 0.7, 0.05], [-3.0, 0.5, -2.9, -0.02], [0.0, 0.0, 0.0, 0.0]])
    got = anchored_offset(xs, a, p)
    assert got.shape == (3, 2)
    for x, g in zip(xs, got):
        ref = Sim2.from_anchored(x, a).apply(p.reshape(1, 2))[0] - x[0:2]
        assert np.allclose(anchored_offset(x, a, p), ref) and np.allclose(g, ref)
    s, c, sn = math.exp(0.05), math.cos(0.7), math.sin(0.7)
    assert np.allclose(got[0], [s * (c * 3.0 - sn * 4.0), s * (sn * 3.0 + c * 4.0)])
