"""Lock confirmation over new planes (`matcher.LockEvidence`, issue #13): a look-alike
place that fits the planes seen from a standpoint better than the true place (two of them
carry a systematic offset that the look-alike happens to have) must not be locked onto
before planes that come into view later confirm it; the normal walk still locks."""

import math

import numpy as np
import pytest

from plane_matcher import synthetic as syn
from plane_matcher.matcher import Candidate, Detections, LockEvidence, MatchConfig
from plane_matcher.model import WallModel
from plane_matcher.plane_set import PlaneSet, PlaneUpdate, WorkingSetConfig, working_set
from plane_matcher.segments import Sim2
from plane_matcher.tracker import Tracker, TrackerConfig

START = np.array([2.0, 1.2])
ODOM = Sim2(1.0, 0.4, 3.0, -2.0)  # map <- odom
LOOKALIKE_SHIFT = np.array([0.0, 40.0])
OFFSET_M = 0.45  # beyond the inlier distance gate (0.3 m)


def _shift_along_normal(seg: tuple[float, ...], d: float) -> tuple[float, float, float, float]:
    x1, y1, x2, y2 = seg
    n = np.array([-(y2 - y1), x2 - x1]) / math.hypot(x2 - x1, y2 - y1)
    return (x1 + d * n[0], y1 + d * n[1], x2 + d * n[0], y2 + d * n[1])


def _lookalike_floor() -> tuple[np.ndarray, dict[int, tuple[float, ...]], np.ndarray]:
    """The test floor plus, 40 m north of it, a copy of what is seen from START in which
    one east-west and one north-south wall stand OFFSET_M off. Returns (walls, the biased
    walls' offset segments by wall id, route)."""
    walls, _ = syn.corridor_floor()
    seen = syn._visible(walls, START, 5.0)
    biased: dict[int, tuple[float, ...]] = {}
    for want_vertical in (False, True):
        for wid, seg in seen:
            vertical = abs(seg[2] - seg[0]) < abs(seg[3] - seg[1])
            if vertical == want_vertical and wid not in biased \
                    and math.hypot(seg[2] - seg[0], seg[3] - seg[1]) > 1.0:
                biased[wid] = _shift_along_normal(walls[wid], OFFSET_M)
                break
    copy = []
    for wid, seg in seen:
        s = np.array(_shift_along_normal(seg, OFFSET_M) if wid in biased else seg)
        copy.append(s + np.tile(LOOKALIKE_SHIFT, 2))
    route = np.array([START, [26.0, 1.2]])
    return np.vstack([walls, np.asarray(copy)]), biased, route


def _run(tracker: Tracker, walls: np.ndarray, model_walls: np.ndarray,
         biased: dict[int, tuple[float, ...]], route: np.ndarray, stand_updates: int,
         rng: np.random.Generator) -> list[tuple[object, float | None]]:
    """Stand at the route's start for `stand_updates` planes updates (2 Hz), then walk it
    at 1 m/s; the biased walls are seen with their offset. Per update: (decision, error of
    the accepted position or None)."""
    model = WallModel(model_walls)
    ps = PlaneSet()
    length = float(np.linalg.norm(route[1] - route[0]))
    u = (route[1] - route[0]) / length
    out = []
    path = 0.0
    for k in range(stand_updates + int(length / 0.5)):
        s = max(0, k - stand_updates) * 0.5
        dev = route[0] + s * u
        ups = []
        for wid, seg in syn._visible(walls, dev, 5.0):
            if wid in biased:
                seg = tuple(float(v) for v in _shift_along_normal(seg, OFFSET_M))
            noisy = syn.perturb(np.asarray([seg]), rng, 0.01, 0.003)
            so = syn.to_odom(noisy, ODOM)[0]
            ups.append(PlaneUpdate(0, ("p", wid), tuple(float(v) for v in so)))
        path = s
        ps.apply(ups, k, path)
        dev_odom = ODOM.inverse().apply(dev[None])[0]
        dets = working_set(ps, dev_odom, path, WorkingSetConfig(noise_m=0.02))
        d = tracker.update(dets, model, dev_odom, path, 0.5 * k)
        err = None
        if d.accepted and d.x is not None:
            err = math.hypot(d.x[0] - dev[0], d.x[1] - dev[1])
        out.append((d, err))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_lookalike_that_fits_the_first_view_better_is_not_locked(seed: int) -> None:
    walls, biased, route = _lookalike_floor()
    real = walls[: len(syn.corridor_floor()[0])]
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(seed))
    res = _run(tr, real, walls, biased, route, 8, np.random.default_rng(seed))
    errs = [e for _, e in res if e is not None]
    # no fix on the look-alike (40 m away) ...
    assert all(e < 1.0 for e in errs), max(errs)
    # ... and the true place is locked once the walk has shown planes beyond the first view
    assert len(errs) > len(res) // 3


def test_without_the_confirmation_the_lookalike_is_locked() -> None:
    """The case above is a real trap: the acceptance without new planes locks on it."""
    walls, biased, route = _lookalike_floor()
    real = walls[: len(syn.corridor_floor()[0])]
    tr = Tracker(MatchConfig(), TrackerConfig(confirm_new_planes=0), np.random.default_rng(0))
    res = _run(tr, real, walls, biased, route, 8, np.random.default_rng(0))
    errs = [e for _, e in res if e is not None]
    assert errs and max(errs) > 30.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_normal_walk_still_locks_quickly(seed: int) -> None:
    walls, route = syn.corridor_floor()
    rng = np.random.default_rng(seed)
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(seed))
    res = _run(tr, walls, walls, {}, route[:2], 0, rng)
    first = next(i for i, (d, _) in enumerate(res) if d.accepted)
    assert first * 0.5 < 10.0  # within 10 s of walking
    errs = [e for _, e in res if e is not None]
    assert max(errs) < 0.15


def _cand(x: list[float], assoc: list[int]) -> Candidate:
    a = np.asarray(assoc)
    return Candidate(np.asarray(x, dtype=float), np.eye(4), np.eye(4), int((a >= 0).sum()),
                     1.0, a, 1.0, 0, 1.0)


def test_evidence_counts_planes_registered_after_the_hypothesis_was_first_seen() -> None:
    cfg = MatchConfig()
    ev = LockEvidence()
    segs = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [2.0, 0.0, 2.0, 1.0]])
    d0 = Detections(segs[:2], 0.05, ("a", "b"))
    assert ev.observe([_cand([5.0, 5.0, 0.0, 0.0], [0, 1])], d0, np.zeros(2), cfg) == [0]
    # the device moved 1 m (odom); the same hypothesis carried by VIO is at (6, 5); a new
    # plane "c" is explained, "b" is not: one new plane
    d1 = Detections(segs, 0.05, ("a", "b", "c"))
    same = _cand([6.0, 5.0, 0.0, 0.0], [0, -1, 2])
    other = _cand([20.0, 5.0, 0.0, 0.0], [0, 1, 2])  # a hypothesis seen first now
    assert ev.observe([same, other], d1, np.array([1.0, 0.0]), cfg) == [1, 0]
    # a hypothesis not carried along (it did not follow the VIO motion) starts again
    assert ev.observe([_cand([6.0, 5.0, 0.0, 0.0], [0, 1, 2])], d1, np.array([4.0, 0.0]),
                      cfg) == [0]


def _straight_corridor() -> tuple[np.ndarray, float]:
    """A 30 m corridor 3 m wide: an end wall at x = 0, its two long walls broken by doors
    at irregular places (parallel planes that come into view one by one) and one cross
    wall at x = CROSS_X on its north side. Returns (walls, CROSS_X)."""
    cross_x = 20.0
    segs = [(0.0, 0.0, 0.0, 3.0)]
    xs = [0.0, 3.5, 9.0, 12.0, 17.5, 21.0, 26.5, 30.0]
    segs += [(a, 0.0, b - 0.9, 0.0) for a, b in zip(xs[:-1], xs[1:])]
    xn = [0.0, 5.0, 8.5, 14.0, 18.0, 23.5, 30.0]
    segs += [(a, 3.0, b - 1.0, 3.0) for a, b in zip(xn[:-1], xn[1:])]
    segs.append((cross_x, 3.0, cross_x, 5.5))
    return np.array(segs), cross_x


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_parallel_new_planes_do_not_confirm_a_lock(seed: int) -> None:
    """New planes that are all parallel to the walk say nothing along it (a look-alike
    shifted along the corridor predicts them as well): the lock waits for a new plane
    that crosses them, here the cross wall, in view within 5 m of it. (Without the
    crossing test the tracker locks after three new door-broken wall pieces, at x = 8.)"""
    walls, cross_x = _straight_corridor()
    route = np.array([[1.5, 1.5], [28.0, 1.5]])
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(seed))
    res = _run(tr, walls, walls, {}, route, 0, np.random.default_rng(seed))
    first = next((k for k, (d, _) in enumerate(res) if d.accepted), None)
    assert first is not None, "the true place was never locked"
    assert cross_x - 5.0 <= route[0, 0] + 0.5 * first <= route[1, 0]
    errs = [e for _, e in res if e is not None]
    assert max(errs) < 0.15


def test_crosses_needs_two_new_lines_at_the_pair_angle() -> None:
    cfg = MatchConfig()
    ev = LockEvidence()
    assert not ev.crosses(0, 0.0)  # nothing observed yet
    deg = math.radians
    # planes a (base), b, c, d: angles 0, 10, 175 (= -5 mod 180) and 60 deg
    def seg(angle_deg: float, x: float) -> list[float]:
        return [x, 0.0, x + math.cos(deg(angle_deg)), math.sin(deg(angle_deg))]
    segs = np.array([seg(0.0, 0.0), seg(10.0, 1.0), seg(175.0, 2.0), seg(60.0, 3.0)])
    ev.observe([_cand([5.0, 5.0, 0.0, 0.0], [0, -1, -1, -1])], Detections(segs[:1], 0.05, ("a",)),
               np.zeros(2), cfg)
    # b and c are new: 10 and -5 deg differ by 15 deg (< 45): parallel for the test
    ev.observe([_cand([5.0, 5.0, 0.0, 0.0], [0, 1, 2, -1])],
               Detections(segs, 0.05, ("a", "b", "c", "d")), np.zeros(2), cfg)
    assert ev.last_new[0] == {"b", "c"}
    assert not ev.crosses(0, deg(45.0))
    assert ev.crosses(0, deg(14.0))  # their 15 deg, across the wrap at 180
    # d (60 deg) is new as well: 50 deg from b
    ev.observe([_cand([5.0, 5.0, 0.0, 0.0], [0, 1, 2, 3])],
               Detections(segs, 0.05, ("a", "b", "c", "d")), np.zeros(2), cfg)
    assert ev.crosses(0, deg(45.0))
    assert not ev.crosses(0, deg(66.0))  # 65 deg (d to c) is the widest pair
