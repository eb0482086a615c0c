"""The core matcher on seeded synthetic layouts: exact recovery, noise, outliers,
ambiguity, and the covariance / prior handling of the refinement."""

import math

import numpy as np
import pytest

from indoorloc_core.geometry import wrap_angle
from plane_matcher import synthetic as syn
from plane_matcher.matcher import Detections, MatchConfig, Prior, match, refine, rival
from plane_matcher.model import WallModel
from plane_matcher.segments import Sim2


def _scene(seed: int, t: Sim2, radius_m: float = 8.0):
    rng = np.random.default_rng(seed)
    walls = syn.random_floor(rng)
    model = WallModel(walls)
    lo, hi = walls[:, :2].min(axis=0) + 3.0, walls[:, :2].max(axis=0) - 3.0
    dev = rng.uniform(lo, hi)
    obs = syn.observe(walls, dev, radius_m, rng)
    anchor = t.inverse().apply(dev[None])[0]  # the device in odom
    return rng, model, dev, obs, syn.to_odom(obs, t), anchor


def _pose_error(c, t: Sim2, anchor) -> tuple[float, float]:
    truth = t.to_anchored(anchor)
    return (math.hypot(c.x[0] - truth[0], c.x[1] - truth[1]),
            abs(float(wrap_angle(float(c.x[2] - truth[2])))))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_noiseless_segments_give_the_similarity_exactly(seed: int) -> None:
    t = Sim2(1.04, -2.1 + seed, 37.0 - 9.0 * seed, -12.5 + 4.0 * seed)
    _, model, _, _, det, anchor = _scene(seed, t)
    cfg = MatchConfig(similarity=True, scale_prior_sigma=100.0)
    res = match(Detections(det, 0.05), model, cfg, anchor, rng=np.random.default_rng(seed))
    best = res.best
    assert best is not None and best.null_dims == 0
    assert best.inliers == det.shape[0]
    # exact up to the solver's convergence threshold (steps below 1e-4 m at a 5 m lever)
    got = best.transform(anchor)
    assert got.scale == pytest.approx(1.04, abs=1e-5)
    assert got.yaw_rad == pytest.approx(float(wrap_angle(t.yaw_rad)), abs=1e-5)
    assert (got.tx, got.ty) == pytest.approx((t.tx, t.ty), abs=1e-4)
    err_xy, _ = _pose_error(best, t, anchor)
    assert err_xy < 1e-4  # the device position itself (0.1 mm)


def test_noiseless_rigid_recovery_is_exact_too() -> None:
    t = Sim2(1.0, 2.5, -140.0, 66.0)
    _, model, _, _, det, anchor = _scene(7, t)
    best = match(Detections(det, 0.05), model, MatchConfig(), anchor).best
    assert best is not None
    err_xy, err_yaw = _pose_error(best, t, anchor)
    assert err_xy < 1e-4 and err_yaw < 1e-5


@pytest.mark.parametrize("seed", [10, 11, 12, 13, 14])
def test_error_is_bounded_under_noise_and_the_covariance_covers_it(seed: int) -> None:
    t = Sim2(1.0, 0.4 * seed, 5.0 * seed, -3.0)
    rng, model, _, _, det, anchor = _scene(seed, t)
    noisy = syn.perturb(det, rng, endpoint_sigma_m=0.02, angle_sigma_rad=math.radians(0.5))
    best = match(Detections(noisy, 0.05), model, MatchConfig(), anchor, rng=rng).best
    assert best is not None and best.null_dims == 0
    err_xy, err_yaw = _pose_error(best, t, anchor)
    assert err_xy < 0.08 and math.degrees(err_yaw) < 0.5
    sig_xy = math.sqrt(float(np.linalg.eigvalsh(best.cov[:2, :2]).max()))
    assert 0.0 < sig_xy < 0.1 and err_xy < 5.0 * sig_xy + 0.01
    assert np.allclose(best.cov, best.cov.T) and np.all(np.linalg.eigvalsh(best.cov[:3, :3]) > 0)


@pytest.mark.parametrize("seed", [20, 21, 22])
def test_outlier_segments_are_rejected(seed: int) -> None:
    t = Sim2(1.0, -1.0, 12.0, 40.0)
    rng, model, _, obs, det, anchor = _scene(seed, t)
    det = syn.perturb(det, rng, 0.01, math.radians(0.3))
    n_true = det.shape[0]
    junk = syn.spurious(anchor, max(4, int(0.4 * n_true)), 6.0, rng)  # clutter, people
    dets = Detections(np.vstack([det, junk]), 0.05)
    best = match(dets, model, MatchConfig(), anchor, rng=rng).best
    assert best is not None
    err_xy, err_yaw = _pose_error(best, t, anchor)
    assert err_xy < 0.1 and math.degrees(err_yaw) < 1.0
    assert (best.assoc[:n_true] >= 0).mean() >= 0.9
    assert (best.assoc[n_true:] >= 0).mean() <= 0.25


def _repeated_rooms() -> np.ndarray:
    walls = []
    for i in range(12):  # identical rooms every 5 m along a corridor
        walls += syn.room(5.0 * i, 0.0, 5.0, 4.0, 2, 2.0, 1.0)
    walls.append((0.0, 6.5, 60.0, 6.5))
    return np.asarray(walls)


@pytest.mark.parametrize("layout", ["repeated_rooms", "rectangle"])
def test_a_symmetric_layout_is_refused_as_ambiguous(layout: str) -> None:
    if layout == "repeated_rooms":
        walls, dev = _repeated_rooms(), np.array([27.5, 5.25])
    else:  # a closed 8 m x 5 m room seen from its centre: 180-degree symmetric
        walls, dev = np.asarray(syn.room(0.0, 0.0, 8.0, 5.0, -1, 0.0, 0.0)), np.array([4.0, 2.5])
    rng = np.random.default_rng(5)
    model = WallModel(walls)
    t = Sim2(1.0, 0.3, -4.0, 9.0)
    obs = syn.observe(walls, dev, 6.0, rng, partial=False)
    anchor = t.inverse().apply(dev[None])[0]
    res = match(Detections(syn.to_odom(obs, t), 0.05), model, MatchConfig(), anchor, rng=rng)
    assert res.best is not None
    other = rival(res.best, res.candidates, 0.8, MatchConfig())
    assert other is not None  # the twin is found, as good as the best...
    assert abs(other.quality - res.best.quality) < 0.05 * res.best.quality
    # ... and lies a period / a half turn away
    d = math.hypot(other.x[0] - res.best.x[0], other.x[1] - res.best.x[1])
    dyaw = abs(float(wrap_angle(float(other.x[2] - res.best.x[2]))))
    assert d > 1.0 or dyaw > math.radians(10.0)


def _corridor_section():
    walls = np.array([[0, 0, 40, 0], [0, 3, 40, 3]], dtype=float)  # only parallel walls
    dev = np.array([20.0, 1.5])
    obs = np.array([[16, 0, 24, 0], [15, 3, 25, 3]], dtype=float)
    return WallModel(walls), dev, obs


def test_an_unconstrained_direction_is_flagged_and_taken_from_the_prior() -> None:
    model, dev, obs = _corridor_section()
    t = Sim2(1.0, 0.0, 0.0, 0.0)
    dets = Detections(obs, 0.05)
    x0 = t.to_anchored(dev) + np.array([0.4, 0.1, 0.01, 0.0])  # off along and across
    cand = np.array([[0], [1]])
    free = refine(x0, dets, model, MatchConfig(), dev, cand)
    assert free is not None and free.null_dims == 1
    assert free.x[1] == pytest.approx(dev[1], abs=1e-6) and free.x[2] == pytest.approx(0, abs=1e-8)
    assert math.sqrt(free.cov[0, 0]) > 100.0  # along the corridor: unknown
    prior = Prior(t.to_anchored(dev) + np.array([0.25, 0.0, 0.0, 0.0]),
                  np.diag([0.2**2, 0.2**2, 0.01**2, 1e-12]))
    with_prior = refine(x0, dets, model, MatchConfig(), dev, cand, prior)
    assert with_prior is not None and with_prior.null_dims == 1
    assert with_prior.x[0] == pytest.approx(dev[0] + 0.25, abs=1e-6)  # the prior's value
    assert math.sqrt(with_prior.cov[0, 0]) == pytest.approx(0.2, rel=1e-3)  # and sigma
    assert math.sqrt(with_prior.cov[1, 1]) < 0.05  # across: from the planes


def test_a_detection_beyond_its_wall_end_pulls_the_transform_back() -> None:
    walls = np.array([[0, 0, 10, 0], [0, 3, 10, 3]], dtype=float)
    model = WallModel(walls)
    dev = np.array([8.0, 1.5])
    obs = np.array([[6, 0, 10, 0], [7, 3, 10, 3]], dtype=float)  # seen up to the wall end
    x0 = np.array([8.4, 1.5, 0.0, 0.0])  # 0.4 m too far along: sticks out by 0.4 m
    c = refine(x0, Detections(obs, 0.05), model, MatchConfig(), dev, np.array([[0], [1]]))
    assert c is not None and c.null_dims == 0
    assert c.x[0] == pytest.approx(8.0, abs=0.02)


def test_a_one_sided_extent_bound_holds_the_estimate_but_not_the_covariance() -> None:
    """A corridor (two long walls) with a 1 m niche: the only hold along the corridor is
    the niche's back wall. A 0.6 m detection of it, stopped at the niche's end, bounds the
    position along on one side only: the covariance must not claim it. The same niche
    seen whole (both ends at its bounds) does pin it. (The tracker's own covariance keeps
    the estimate's information: its search windows and gates are tuned on it.)"""
    walls = np.array([[-30, 0, 30, 0], [-30, 3, 10, 3], [11, 3, 30, 3], [10, 3, 10, 3.2],
                      [10, 3.2, 11, 3.2], [11, 3.2, 11, 3]], dtype=float)
    model = WallModel(walls)
    dev = np.array([10.0, 1.5])
    long_walls = np.array([[5, 0, 15, 0], [5, 3, 9.5, 3]], dtype=float)
    k_back = int(np.nonzero(np.all(np.isclose(model.segs, [10, 3.2, 11, 3.2]), axis=1))[0][0])
    k_lo = int(np.nonzero(np.all(np.isclose(model.segs, [-30, 3, 10, 3]), axis=1))[0][0])
    cand = np.array([[0], [k_lo], [k_back]])
    cfg = MatchConfig()
    part = np.vstack([long_walls, [[10.0, 3.2, 10.6, 3.2]]])  # the niche's first 0.6 m
    c = refine(np.array([10.0, 1.5, 0.0, 0.0]), Detections(part, 0.05), model, cfg, dev, cand)
    assert c is not None and c.x[0] == pytest.approx(10.0, abs=0.02)
    assert c.cov_fix is not None
    assert math.sqrt(c.cov_fix[0, 0]) > 10.0  # along: not constrained (no prior)
    assert math.sqrt(c.cov_fix[1, 1]) < 0.05  # across: the walls
    assert math.sqrt(c.cov[0, 0]) < 0.2  # the tracker's own: the estimate's information
    whole = np.vstack([long_walls, [[10.0, 3.2, 11.0, 3.2]]])
    c = refine(np.array([10.0, 1.5, 0.0, 0.0]), Detections(whole, 0.05), model, cfg, dev, cand)
    assert c is not None and c.cov_fix is not None and math.sqrt(c.cov_fix[0, 0]) < 0.2


def test_the_published_covariance_counts_the_drift_at_the_measured_rate() -> None:
    """VIO drifting 3x faster than the configured plane_drift_per_m: planes still weighted
    by the configured sigma, but a drift_scale of 3 (the measured rate over the configured
    one, drift_rate.py) makes the published covariance cover the larger shared drift; with
    the configured rate (scale 1) it is overconfident."""
    rng = np.random.default_rng(7)
    walls = syn.random_floor(rng)
    model = WallModel(walls)
    t = Sim2(1.0, 0.3, 4.0, -2.0)
    nees = {1.0: [], 3.0: []}
    for _ in range(40):
        lo, hi = walls[:, :2].min(axis=0) + 3.0, walls[:, :2].max(axis=0) - 3.0
        dev = rng.uniform(lo, hi)
        det = syn.to_odom(syn.observe(walls, dev, 8.0, rng), t)
        anchor = t.inverse().apply(dev[None])[0]
        d = 0.02 * rng.uniform(0.0, 10.0, det.shape[0])  # configured rate x age
        noisy = syn.perturb(det, rng, endpoint_sigma_m=0.02)
        shift = 3.0 * d[:, None] * rng.normal(0.0, 1.0, 2)[None, :]  # the true drift: 3x
        noisy[:, 0:2] += shift
        noisy[:, 2:4] += shift
        for scale in nees:
            dets = Detections(noisy, np.hypot(0.05, d), (), d)
            dets.drift_scale = scale
            best = match(dets, model, MatchConfig(), anchor, rng=np.random.default_rng(1)).best
            assert best is not None and best.cov_fix is not None
            e = best.x[:2] - t.to_anchored(anchor)[:2]
            nees[scale].append(float(e @ np.linalg.solve(best.cov_fix[:2, :2], e)))
    assert 0.9 < np.median(nees[3.0]) < 2.0  # chi-square(2) median 1.39
    assert np.median(nees[1.0]) > 2.5


def test_the_published_covariance_formula_by_hand() -> None:
    """_published_cov_sc on three rows with every matrix written out: A = J' W J,
    B = A^-1 J' W, cov = B diag(sigma^2 - d^2) B' + (B diag(s d) J_c)(B diag(s d) J_c)',
    s the drift scale (all three directions constrained, no prior, reduced chi-square
    below 1 so kappa = 1, no lever scaling)."""
    from plane_matcher.matcher import _published_cov_sc

    jac = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -1.0], [0.6, 0.8, 2.0]])
    sig = np.array([0.1, 0.2, 0.1])
    d = np.array([0.0, 0.1, 0.05])  # drift part of each row's sigma (its detection's)
    w = 1.0 / sig**2
    r = np.zeros(3)
    rows = (r, jac, w, w * r * r, np.ones(3, dtype=bool), sig, np.array([0, 1, 2]))
    a = jac.T @ np.diag(w) @ jac
    s = 2.5
    # by hand: the response of the estimate to each row's error, B (3 x 3)
    b = np.linalg.inv(a) @ jac.T @ np.diag(w)
    indep = b @ np.diag(sig**2 - d**2) @ b.T
    m = b @ np.diag(s * d) @ jac[:, 0:2]  # a plane's drift moves its row by n . u
    want = indep + m @ m.T
    got = _published_cov_sc(a, None, 1e-6, rows, 0.5, np.ones(3), d, s)
    assert np.allclose(got, want, rtol=1e-10, atol=1e-14)
    # scale 0: only the plane noise; scale 1 and d = 0: the plain inverse information
    assert np.allclose(_published_cov_sc(a, None, 1e-6, rows, 0.5, np.ones(3), d, 0.0), indep)
    assert np.allclose(_published_cov_sc(a, None, 1e-6, rows, 0.5, np.ones(3), 0 * d, 1.0),
                       np.linalg.inv(a))


def test_the_published_covariance_counts_the_drift_shared_by_all_planes() -> None:
    """Planes registered d_i = drift x age ago all moved by the same drift (one vector,
    scaled by their ages): that error does not average out over planes. The published
    covariance (cov_fix) covers it, NEES ~ 2 in 2-D; the refinement's own covariance,
    which counts each plane's sigma as independent, is overconfident."""
    rng = np.random.default_rng(5)
    walls = syn.random_floor(rng)
    model = WallModel(walls)
    t = Sim2(1.0, 0.3, 4.0, -2.0)
    nees_fix, nees_own = [], []
    for _ in range(60):
        lo, hi = walls[:, :2].min(axis=0) + 3.0, walls[:, :2].max(axis=0) - 3.0
        dev = rng.uniform(lo, hi)
        det = syn.to_odom(syn.observe(walls, dev, 8.0, rng), t)
        anchor = t.inverse().apply(dev[None])[0]
        d = 0.02 * rng.uniform(0.0, 20.0, det.shape[0])  # up to 20 m walked since
        noisy = syn.perturb(det, rng, endpoint_sigma_m=0.02)
        shift = d[:, None] * rng.normal(0.0, 1.0, 2)[None, :]  # one drift for all
        noisy[:, 0:2] += shift
        noisy[:, 2:4] += shift
        best = match(Detections(noisy, np.hypot(0.05, d), (), d), model, MatchConfig(), anchor,
                     rng=rng).best
        assert best is not None and best.cov_fix is not None
        e = best.x[:2] - t.to_anchored(anchor)[:2]
        nees_fix.append(float(e @ np.linalg.solve(best.cov_fix[:2, :2], e)))
        nees_own.append(float(e @ np.linalg.solve(best.cov[:2, :2], e)))
    # the median of a chi-square with 2 dof is 1.39 (its mean would follow the few trials
    # whose large shift put a plane on the wrong wall)
    assert 0.9 < np.median(nees_fix) < 2.0
    assert np.median(nees_own) > 5.0
    # without drift the published covariance is the refinement's own (one-sided bounds
    # aside): noise alone averages out
    best = match(Detections(det, 0.05), model, MatchConfig(), anchor).best
    assert best is not None and best.cov_fix is not None
    assert np.allclose(best.cov_fix[:3, :3], best.cov[:3, :3], rtol=0.2)
