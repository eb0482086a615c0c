"""The temporal logic on simulated walks: relocalization from an unknown start, temporal
consistency against a sudden jump, loss and recovery, refusal in a symmetric building, and
an outside prior choosing the twin of a building symmetric under a half turn, and the lock
watch (`priors.LockWatch`, issue #13): while tracking, outside statements (marker-fix
positions, headings) that keep contradicting the lock, mutually consistent and on a
distinct transform, drop it back to LOST, where the priors choose again among the
matcher's own candidates; one outlier or a consistent bias smaller than the matcher's
resolution never ends a correct lock."""

import copy
import dataclasses
import math

import numpy as np
import pytest

from plane_matcher import synthetic as syn
from plane_matcher.matcher import MatchConfig
from plane_matcher.model import WallModel
from plane_matcher.plane_set import PlaneSet, PlaneUpdate, WorkingSetConfig, working_set
from plane_matcher.priors import HeadingTerm, LockWatch, OutsidePrior, PointTerm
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


def _rooms_walk() -> tuple[syn.Walk, WallModel]:
    """A corridor past 16 identical rooms (5 m apart), walked along, its ends out of view:
    every position one room over fits the planes as well."""
    walls = []
    for i in range(16):
        walls += syn.room(5.0 * i, 0.0, 5.0, 4.0, 2, 2.0, 1.0)
    walls += [(0.0, 6.5, 80.0, 6.5)]
    walls = np.asarray(walls)
    route = np.array([[20.0, 5.25], [60.0, 5.25]])
    walk = syn.Walk(walls, route, np.random.default_rng(3), Sim2(1.0, 1.0, 3.0, 4.0),
                    radius_m=5.0)
    return walk, WallModel(walls)


def test_no_fix_in_a_building_of_identical_rooms() -> None:
    walk, model = _rooms_walk()
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(3))
    res = _run(walk, model, tr)
    assert not any(d.accepted for _, d, _ in res)
    assert sum(d.status == "ambiguous" for _, d, _ in res) > len(res) // 2


def _remembering(walk: syn.Walk, shift=(0.0, 0.0), sigma_m: float = 0.1,
                 walked_m: float = 0.0, cfg: TrackerConfig | None = None) -> Tracker:
    """A tracker LOST at the walk's start with a lost lock's memory (`Tracker.memory`): the
    true transform there with its position moved by `shift`, sigma `sigma_m`, last
    accepted `walked_m` metres of walking before."""
    tr = Tracker(MatchConfig(), cfg or TrackerConfig(), np.random.default_rng(3))
    a = walk.odom[0, :2].copy()
    x = walk.map_from_odom[0].to_anchored(a)
    x[0:2] += np.asarray(shift)
    tr.memory = _Estimate(x, np.diag([sigma_m**2, sigma_m**2, 1e-4, 1e-12]), a, -walked_m,
                          walk.t_s[0])
    return tr


def test_a_lost_lock_remembers_its_room_among_identical_rooms() -> None:
    """Lost (its matches stopped fitting) in the corridor of identical rooms, the tracker's
    own last estimate, carried by VIO, chooses the room: it locks within a few updates,
    on the remembered room. That memory is what decides: one room over, it locks one room
    over; carried so far that its sigma exceeds `max_prior_sigma_m`, it is forgotten and
    the tracker refuses as without it."""
    walk, model = _rooms_walk()
    tr = _remembering(walk)
    res = _run(walk, model, tr)
    first = next(i for i, (_, d, _) in enumerate(res) if d.accepted)
    assert first <= 6 and tr.state == TRACKING and tr.memory is None
    errs = [e for _, _, e in res if e is not None]
    assert max(errs) < 0.15 and len(errs) > 0.8 * (len(res) - first)
    res = _run(walk, model, _remembering(walk, shift=(5.0, 0.0)),
               truth_map=Sim2(1.0, 0.0, 5.0, 0.0))
    errs = [e for _, _, e in res if e is not None]
    assert errs and max(errs) < 0.15  # one room over, as remembered
    tr = _remembering(walk, walked_m=2000.0)  # sqrt(2) 0.02 x 2000 m: far beyond 3 m
    res = _run(_first_updates(walk, 20), model, tr)
    assert tr.memory is None and not any(d.accepted for _, d, _ in res)


@pytest.mark.parametrize("remember", [True, False])
def test_a_lock_whose_matches_stop_fitting_is_remembered_when_lost(remember: bool) -> None:
    """A lock 3 m off (across the corridor) is rejected by every match until it is lost;
    its last estimate, with the published covariance, becomes the memory (`lost_memory`)."""
    walk, model = _rooms_walk()
    tr = Tracker(MatchConfig(), TrackerConfig(lost_memory=remember), np.random.default_rng(3))
    a = walk.odom[0, :2].copy()
    x = walk.map_from_odom[0].to_anchored(a)
    x[1] += 3.0
    tr.state = TRACKING
    tr.est = _Estimate(x, np.diag([0.01, 0.01, 1e-4, 1e-12]), a, 0.0, walk.t_s[0])
    tr.est_published = np.diag([0.04, 0.04, 1e-4, 1e-12])
    res = _run(_first_updates(walk, 8), model, tr)
    lost = next(i for i, (_, d, _) in enumerate(res) if d.status == "lost")
    assert lost == TrackerConfig().lost_after_updates - 1
    if remember:
        assert tr.memory is not None and tr.memory_tight
        assert tr.memory.cov[0, 0] == pytest.approx(0.04)
    else:
        assert tr.memory is None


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


# ------------------------------------------------------------------ lock watch
OFF = TrackerConfig(lock_drop_statements=0)


def _fix(walk, k: int, offset=(0.0, 0.0), sigma_m: float = 1.0) -> PointTerm:
    """A marker fix at VIO frame k: the truth plus `offset`, covariance sigma_m^2 I."""
    return PointTerm(walk.odom[k, :2].copy(), walk.truth[k, :2] + np.asarray(offset),
                     np.eye(2) * sigma_m**2, key=("fix", k))


def _wrong_then_fixes(walk, from_k: int):
    """A heading 20 deg from the *wrong* twin (a disturbed magnetometer: it makes the first
    lock the wrong one) until VIO frame `from_k`; from then on a heading 20 deg from the
    truth and marker fixes at the truth."""
    wrong = _heading_prior(walk, math.pi + math.radians(20.0))
    right = _heading_prior(walk, math.radians(20.0))

    def at(k: int) -> OutsidePrior:
        if k < from_k:
            return wrong(k)
        return OutsidePrior(right(k).terms + (_fix(walk, k),), ("test",))
    return at


@pytest.mark.parametrize("seed", [0, 1])
def test_a_contradicted_wrong_lock_is_dropped_and_the_right_one_taken(seed: int) -> None:
    walk, model, twin = _twin_walk(seed)
    from_k = walk.planes[24][0]  # 12 s in: the wrong lock is long established
    outside = _wrong_then_fixes(walk, from_k)
    # without the watch, the wrong twin is kept to the end, whatever the fixes say
    res = _run(walk, model, Tracker(MatchConfig(), OFF, np.random.default_rng(seed)),
               outside=outside, truth_map=twin)
    on_twin = [e for _, _, e in res if e is not None]
    assert on_twin and max(on_twin) < 0.15 and len(on_twin) > 0.6 * len(res)
    # with it, the lock is dropped and the right twin (which the fixes favour) taken
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(seed))
    res = _run(walk, model, tr, outside=outside)
    drops = [i for i, (_, d, _) in enumerate(res) if d.lock_dropped]
    assert len(drops) == 1 and tr.drops == 1
    t_drop = res[drops[0]][0]
    assert t_drop < walk.t_s[from_k] + 8.0  # a few fixes and 3 m after they began
    after = [e for _, d, e in res[drops[0]:] if d.accepted]
    assert len(after) > 20 and max(after) < 0.15  # every later fix on the truth


def _right_with_bad_fixes(walk, outlier_k: int, bias=(0.8, 0.0), sigma_m: float = 0.2):
    """A heading 20 deg from the truth; marker fixes every update, biased by `bias` (m)
    with a covariance that claims sigma_m (so each is far outside its gate), and at VIO
    frame `outlier_k` one fix 20 m off."""
    head = _heading_prior(walk, math.radians(-20.0))

    def at(k: int) -> OutsidePrior:
        off = (20.0, -5.0) if k == outlier_k else bias
        return OutsidePrior(head(k).terms + (_fix(walk, k, off, sigma_m),), ("test",))
    return at


def test_a_correct_lock_survives_an_outlier_and_a_consistent_small_bias() -> None:
    walk, model, _ = _twin_walk(2)
    outside = _right_with_bad_fixes(walk, walk.planes[30][0])
    tr = Tracker(MatchConfig(), TrackerConfig(), np.random.default_rng(2))
    res = _run(walk, model, tr, outside=outside)
    assert tr.drops == 0 and not any(d.lock_dropped for _, d, _ in res)
    errs = [e for _, _, e in res if e is not None]
    assert errs and max(errs) < 0.15
    # and every decision is what it is without the watch
    ref = _run(walk, model, Tracker(MatchConfig(), OFF, np.random.default_rng(2)),
               outside=outside)
    assert [d.status for _, d, _ in res] == [d.status for _, d, _ in ref]


def _watch_case(offsets, sigma_m=0.3, step_m=1.5):
    """A lock at the identity (anchored at the origin, tight) and statements made while
    walking east `step_m` per statement, each at the true position plus its offset."""
    x = np.zeros(4)
    cov = np.diag([0.01, 0.01, 1e-4, 0.0])
    w = LockWatch(3, 3.0, 0.001)
    terms = [PointTerm(np.array([i * step_m, 0.0]), np.array([i * step_m, 0.0]) + off,
                       np.eye(2) * sigma_m**2, key=i) for i, off in enumerate(offsets)]
    for i, t in enumerate(w.new_terms(OutsidePrior(tuple(terms)))):
        w.observe([t], x, cov, np.zeros(2), i * step_m, float(i))
    n = len(offsets) - 1
    return w, w.verdict(x, np.zeros(2), n * step_m, float(n), MatchConfig(), (0.05, 0.005, 0.0))


def test_watch_verdict_needs_consistent_distinct_contradictions() -> None:
    far = np.array([6.0, 2.0])
    w, alt = _watch_case([far, far, far])  # three agreeing statements 6.3 m away
    assert alt is not None and np.allclose(alt[:2], far, atol=0.05)
    _, alt = _watch_case([far, far])  # too few
    assert alt is None
    _, alt = _watch_case([far, far, far], step_m=0.5)  # one view: 1 m of walking
    assert alt is None
    _, alt = _watch_case([far, -far, far + [0.0, 5.0]])  # contradicting, but each its own way
    assert alt is None
    _, alt = _watch_case([np.array([0.8, 0.0])] * 4)  # outside the gate but within 1 m
    assert alt is None
    w, alt = _watch_case([far, far, np.zeros(2), far])  # one agreeing statement resets
    assert alt is None and len(w.held) == 1
    # a repeated statement (same key) counts once
    w = LockWatch(3, 3.0, 0.001)
    t = PointTerm(np.zeros(2), far, np.eye(2) * 0.09, key="k")
    assert len(w.new_terms(OutsidePrior((t, t)))) == 1
    assert w.new_terms(OutsidePrior((dataclasses.replace(t),))) == []
    # positions 14 m along the corridor while the headings agree with the lock (a wrong
    # place at the right heading): the headings fit the alternative too, the lock drops
    w = LockWatch(3, 3.0, 0.001)
    lock, lcov = np.zeros(4), np.diag([0.01, 0.01, 1e-4, 0.0])
    for i in range(4):
        o = np.array([1.5 * i, 0.0])
        w.observe([HeadingTerm(0.05, math.radians(25.0) ** 2),
                   PointTerm(o, o + [14.0, 0.0], np.eye(2), key=i)], lock, lcov,
                  np.zeros(2), 1.5 * i, float(i))
    alt = w.verdict(lock, np.zeros(2), 4.5, 3.0, MatchConfig(), (0.05, 0.005, 0.0))
    assert alt is not None and np.allclose(alt[:3], [14.0, 0.0, 0.0], atol=0.1)
    # ... but headings that contradict the positions' alternative (these positions imply
    # a 90 deg turn; the headings, tight, point at the lock's yaw) keep it
    w = LockWatch(3, 3.0, 0.001)
    for i in range(4):
        o = np.array([1.5 * i, 0.0])
        w.observe([HeadingTerm(0.0, 1e-4), PointTerm(o, np.array([14.0, 1.5 * i]),
                                                     np.eye(2) * 0.01, key=i)],
                  lock, lcov, np.zeros(2), 1.5 * i, float(i))
    assert w.verdict(lock, np.zeros(2), 4.5, 3.0, MatchConfig(), (0.05, 0.005, 0.0)) is None
    # headings alone: the yaw is tested, the position kept
    w = LockWatch(3, 3.0, 0.001)
    hs = [HeadingTerm(math.pi - 0.1 * i, math.radians(25.0) ** 2, key=i) for i in range(3)]
    for i, h in enumerate(hs):
        w.observe([h], np.zeros(4), np.diag([0.01, 0.01, 1e-4, 0.0]), np.zeros(2),
                  2.0 * i, float(i))
    alt = w.verdict(np.zeros(4), np.zeros(2), 4.0, 2.0, MatchConfig(), (0.05, 0.005, 0.0))
    assert alt is not None and abs(abs(alt[2]) - (math.pi - 0.1)) < 0.05
    assert np.allclose(alt[:2], 0.0)


def _aging_corridor(rng: np.random.Generator, length_m: float = 60.0):
    """A straight corridor 2.4 m wide along x: both walls in pieces of 4-7 m (collinear,
    no gaps: one chain each side, so nothing fixes the position along it). Returns the
    walls (map) and the pieces as one detector would register them at the start."""
    walls = []
    for y in (0.0, 2.4):
        x = 0.0
        while x < length_m:
            step = float(rng.uniform(4.0, 7.0))
            walls.append((x, y, min(x + step, length_m), y))
            x += step
    walls_a = np.asarray(walls, dtype=np.float64)
    return walls_a, syn.perturb(walls_a, rng, 0.01, 0.002)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_lock_along_aging_parallel_walls_keeps_tracking(seed: int) -> None:
    """A straight walk along a corridor whose walls were all registered at the start (the
    detector registers a wall's line once and only extends it): every plane ages with the
    distance walked, so the support of the good lock falls below `min_support` (2) within
    about 25 m although its inliers agree with the prior. The tracking threshold
    (`track_min_support`) keeps the lock; with the acquisition threshold it is lost."""
    rng = np.random.default_rng(seed)
    walls, registered = _aging_corridor(rng)
    model = WallModel(walls)
    t_mo = Sim2(1.0, 0.4, 3.0, -2.0)  # map <- odom at the start
    ps = PlaneSet()
    segs_odom = syn.to_odom(registered, t_mo)
    ps.apply([PlaneUpdate(0, ("p", i), tuple(map(float, s))) for i, s in enumerate(segs_odom)],
             0, 0.0)

    def walk(cfg: TrackerConfig) -> tuple[list[str], Tracker]:
        tr = Tracker(MatchConfig(), cfg, np.random.default_rng(seed))
        start = np.array([2.0, 1.2])
        a0 = t_mo.inverse().apply(start[None])[0]
        tr.state = TRACKING
        tr.est = _Estimate(t_mo.to_anchored(a0), np.diag([0.01, 0.01, 1e-4, 1e-12]), a0, 0.0,
                           0.0)
        states = []
        for k in range(1, 90):  # 0.5 m per update up to 44.5 m
            path = 0.5 * k
            # VIO drift along the corridor (0.5 %): the planes in odom stay where they were
            truth = start + [path, 0.0]
            odom_xy = t_mo.inverse().apply((truth - [0.005 * path, 0.0])[None])[0]
            dets = working_set(ps, odom_xy, path, WorkingSetConfig())
            tr.update(dets, model, odom_xy, path, 0.5 * path)
            states.append(tr.state)
        return states, tr

    dets_end = working_set(ps, t_mo.inverse().apply(np.array([[40.0, 1.2]]))[0], 40.0,
                           WorkingSetConfig())
    assert dets_end.m >= 4 and dets_end.weight.sum() < 2.0  # the support has decayed
    states, tr = walk(TrackerConfig())
    assert all(s == TRACKING for s in states)
    assert tr.est is not None and abs(tr.est.path_m - 44.5) < 1.0  # accepted to the end
    states, _ = walk(TrackerConfig(track_min_support=2.0))  # the old rule: one threshold
    assert LOST in states
