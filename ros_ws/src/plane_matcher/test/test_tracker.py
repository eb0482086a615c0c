"""The temporal logic on simulated walks: relocalization from an unknown start, temporal
consistency against a sudden jump, loss and recovery, refusal in a symmetric building, and
an outside prior choosing the twin of a building symmetric under a half turn."""

import copy
import math

import numpy as np
import pytest

from plane_matcher import synthetic as syn
from plane_matcher.matcher import MatchConfig
from plane_matcher.model import WallModel
from plane_matcher.plane_set import PlaneSet, PlaneUpdate, WorkingSetConfig, working_set
from plane_matcher.priors import HeadingTerm, OutsidePrior, PointTerm
from plane_matcher.segments import Sim2
from plane_matcher.tracker import LOST, TRACKING, Tracker, TrackerConfig, _Estimate, propagate


def _run(walk: syn.Walk, model: WallModel, tracker: Tracker, jump_at: int | None = None,
         jump: Sim2 | None = None, outside=None, truth_map: Sim2 | None = None):
    """Feed a walk's planes to the tracker (optionally applying `jump` to the odom frame
    from update `jump_at` on, as a VIO reset would; `outside(k)`: the outside prior at VIO
    frame k); returns per update (time, decision, error of the accepted position against
    the truth, or against `truth_map` applied to it, or None)."""
    ps = PlaneSet()
    out = []
    path = 0.0
    for n, (k, ups) in enumerate(walk.planes):
        if k:
            path += float(np.hypot(*(walk.odom[k, :2] - walk.odom[k - 1, :2]))) * 5
        odom_xy = walk.odom[k, :2]
        segs = [seg for _, seg in ups]
        if jump is not None and jump_at is not None and n >= jump_at:
            odom_xy = jump.apply(odom_xy[None])[0]
            segs = [tuple(jump.apply_segments(np.asarray([s]))[0]) for s in segs]
        ps.apply([PlaneUpdate(0, ("p", wid), tuple(map(float, s)))
                  for (wid, _), s in zip(ups, segs)], k, path)
        dets = working_set(ps, odom_xy, path, WorkingSetConfig(noise_m=0.02))
        d = tracker.update(dets, model, odom_xy, path, walk.t_s[k],
                           outside(k) if outside is not None else None)
        err = None
        if d.accepted and d.x is not None:
            ref = walk.truth[k, :2] if truth_map is None else truth_map.apply(
                walk.truth[k:k + 1, :2])[0]
            err = math.hypot(d.x[0] - ref[0], d.x[1] - ref[1])
        out.append((walk.t_s[k], d, err))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_global_relocalization_from_an_unknown_start(seed: int) -> None:
    rng = np.random.default_rng(seed)
    walls, route = syn.corridor_floor()
    start = Sim2(1.0, float(rng.uniform(-math.pi, math.pi)), *rng.uniform(-200, 200, 2))
    walk = syn.Walk(walls, route, rng, start)
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(seed))
    res = _run(walk, WallModel(walls), tr)
    first = next(i for i, (_, d, _) in enumerate(res) if d.accepted)
    assert res[first][0] < 10.0  # locked within 10 s of walking
    errs = [e for _, _, e in res if e is not None]
    assert max(errs) < 0.15 and len(errs) > 0.8 * (len(res) - first)
    assert tr.state == TRACKING


def test_a_jump_is_not_accepted_at_once_then_relocalized() -> None:
    rng = np.random.default_rng(4)
    walls, route = syn.corridor_floor()
    walk = syn.Walk(walls, route, rng, Sim2(1.0, 0.5, 10.0, -5.0))
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(4))
    jump_at = 40
    res = _run(walk, WallModel(walls), tr, jump_at, Sim2(1.0, 0.3, 2.0, -1.5))
    assert any(d.accepted for _, d, _ in res[:jump_at])
    # right after the jump the old lock no longer explains the planes: nothing accepted
    after = [d for _, d, _ in res[jump_at:jump_at + 3]]
    assert not any(d.accepted for d in after)
    # ... later the matcher relocalizes (lost, then a global lock) and is right again
    assert any(d.status == "lost" or d.state == LOST for _, d, _ in res[jump_at:])
    late = [e for _, d, e in res[jump_at + 12:] if e is not None]
    assert late and max(late) < 0.15


def test_no_fix_in_a_building_of_identical_rooms() -> None:
    walls = []
    for i in range(16):
        walls += syn.room(5.0 * i, 0.0, 5.0, 4.0, 2, 2.0, 1.0)
    walls += [(0.0, 6.5, 80.0, 6.5)]
    walls = np.asarray(walls)
    route = np.array([[20.0, 5.25], [60.0, 5.25]])  # along the corridor, ends out of view
    walk = syn.Walk(walls, route, np.random.default_rng(3), Sim2(1.0, 1.0, 3.0, 4.0),
                    radius_m=5.0)
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(3))
    res = _run(walk, WallModel(walls), tr)
    assert not any(d.accepted for _, d, _ in res)
    assert sum(d.status == "ambiguous" for _, d, _ in res) > len(res) // 2


def test_prior_propagation_moves_the_anchor_and_grows_the_covariance() -> None:
    cfg = TrackerConfig(xy_rw_m_per_sqrt_m=0.1, yaw_rw_rad_per_sqrt_m=0.01)
    t = Sim2(1.0, 0.6, 3.0, -2.0)
    a0, a1 = np.array([1.0, 1.0]), np.array([4.0, 5.0])
    est = _Estimate(t.to_anchored(a0), np.diag([0.01, 0.01, 1e-4, 1e-12]), a0, 10.0, 0.0)
    p = propagate(est, a1, 35.0, 20.0, cfg)
    assert p.x == pytest.approx(t.to_anchored(a1))  # c' = T(a')
    # the position variance grows by the random walk and by yaw x lever (5 m)
    want = 0.01 + 0.1**2 * 25.0 + 1e-4 * 25.0
    assert np.trace(p.cov[:2, :2]) == pytest.approx(2 * (0.01 + 0.1**2 * 25.0) + 1e-4 * 25.0)
    assert p.cov[2, 2] == pytest.approx(1e-4 + 0.01**2 * 25.0 + cfg.yaw_rw_rad_per_sqrt_s**2 * 20)
    assert max(np.linalg.eigvalsh(p.cov[:2, :2])) <= want + 1e-12


def _twin_walk(seed: int):
    walls, route, twin = syn.symmetric_floor()
    rng = np.random.default_rng(seed)
    start = Sim2(1.0, float(rng.uniform(-math.pi, math.pi)), *rng.uniform(-200, 200, 2))
    return syn.Walk(walls, route, rng, start), WallModel(walls), twin


def _first_updates(walk: syn.Walk, n: int) -> syn.Walk:
    """The walk with only its first `n` planes updates (a refusal is a global search every
    time: slow to run over the whole walk)."""
    short = copy.copy(walk)
    short.planes = walk.planes[:n]
    return short


def _heading_prior(walk: syn.Walk, off_rad: float, sigma_deg: float = 25.0):
    """A rough device heading, `off_rad` from the truth, as the transform yaw it implies
    through the VIO yaw (what the component makes of /pdr/odom)."""
    def at(k: int) -> OutsidePrior:
        yaw = walk.truth[k, 2] + off_rad - walk.odom[k, 2]
        return OutsidePrior((HeadingTerm(yaw, math.radians(sigma_deg) ** 2),), ("test",))
    return at


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_rough_heading_picks_the_right_twin_of_a_symmetric_building(seed: int) -> None:
    walk, model, _ = _twin_walk(seed)
    # without a prior the half-turn twin blocks every lock (the first 30 updates, 15 s)
    res = _run(_first_updates(walk, 30), model,
               Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(seed)))
    assert not any(d.accepted for _, d, _ in res)
    assert sum(d.status == "ambiguous" for _, d, _ in res) > 0.9 * len(res)
    # a heading 20 deg off (either sign) separates the twins: the right one, soon
    off = math.radians(20.0 if seed % 2 else -20.0)
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(seed))
    res = _run(walk, model, tr, outside=_heading_prior(walk, off))
    first = next(i for i, (_, d, _) in enumerate(res) if d.accepted)
    assert res[first][0] < 10.0
    assert any(d.prior_ruled_out > 0 for _, d, _ in res[:first + 1])
    errs = [e for _, _, e in res if e is not None]
    assert max(errs) < 0.15 and len(errs) > 0.8 * (len(res) - first)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_prior_is_what_decides_between_the_twins(seed: int) -> None:
    """The planes fit both twins equally: a heading pointing at the wrong one (20 deg from
    it) locks the matcher onto the wrong one, and a heading between the two (90 deg from
    both) decides nothing."""
    walk, model, twin = _twin_walk(seed)
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(seed))
    res = _run(walk, model, tr, outside=_heading_prior(walk, math.pi + math.radians(20.0)),
               truth_map=twin)
    errs = [e for _, _, e in res if e is not None]
    assert errs and max(errs) < 0.15  # on the twin of the truth
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(seed))
    res = _run(_first_updates(walk, 30), model, tr,
               outside=_heading_prior(walk, math.radians(90.0)))
    assert not any(d.accepted for _, d, _ in res)


def test_a_position_prior_picks_the_right_twin() -> None:
    """A marker fix 1 m off (sigma 1 m), carried through VIO, separates twins 50 m apart."""
    walk, model, _ = _twin_walk(3)

    def at(k: int) -> OutsidePrior:
        return OutsidePrior((PointTerm(walk.odom[k, :2].copy(), walk.truth[k, :2] + [0.7, -0.7],
                                       np.eye(2)),))

    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(3))
    res = _run(walk, model, tr, outside=at)
    errs = [e for _, _, e in res if e is not None]
    assert errs and max(errs) < 0.15
