"""The fusion filter through the component on a simulated recording with synthetic fixes
(truth + noise, planted outliers): consistency (NEES), gating, no output before the first
fix, timeouts with diagnostics and recovery, VIO jumps, late fixes."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.stats import chi2

from indoorloc_core import msgs
from pdr_fusion.adapters import STALE, diagnostic_level
from pdr_fusion.component import PdrFusionComponent
from pdr_fusion.synthetic import TruthFixSource

S = 1_000_000_000
Drive = Callable[..., list[tuple[int, Any]]]
Truth = Callable[[Path], tuple[np.ndarray, np.ndarray]]


def fusion(**kw: Any) -> PdrFusionComponent:
    return PdrFusionComponent({"magnetic_declination_deg": 3.5, **kw})


def odoms(outs: list[tuple[int, Any]], topic: str = "/localization/odom") -> list[Any]:
    return [o.msg for _, o in outs if o.topic == topic]


def xy_cov(m: Any) -> tuple[np.ndarray, np.ndarray, int]:
    p = m.pose.pose.position
    c = np.asarray(m.pose.covariance).reshape(6, 6)[:2, :2]
    return np.array([p.x, p.y]), c, msgs.stamp_to_ns(m.header.stamp)


def errors(outs: list[tuple[int, Any]], truth: tuple[np.ndarray, np.ndarray]
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps, position errors (N, 2), covariances (N, 2, 2)) of /localization/odom."""
    t_gt, xy_gt = truth
    ts, es, cs = [], [], []
    for m in odoms(outs):
        p, c, t = xy_cov(m)
        g = np.array([np.interp(t, t_gt, xy_gt[:, 0]), np.interp(t, t_gt, xy_gt[:, 1])])
        ts.append(t)
        es.append(p - g)
        cs.append(c)
    return np.asarray(ts), np.asarray(es), np.asarray(cs)


def test_consistent_on_simulated_data(sim_demo: Path, driver: Drive, truth_of: Truth) -> None:
    """NEES of the position at 1 Hz within the chi-square bounds of its mean, from the first
    fix on (start_confirm_s 0: one source, published at once; the first 10 s, the start's
    own convergence, are part of what is checked, as before the start gate existed)."""
    comp = fusion(start_confirm_s=0.0)
    src = TruthFixSource({"period_s": 3.0, "sigma_m": 0.15, "yaw_sigma_deg": 2.0, "seed": 3})
    outs = driver([comp, src], sim_demo / "input")
    t, e, c = errors(outs, truth_of(sim_demo / "input"))
    assert t.size > 1000
    pick = []
    next_t = t[0] + 2 * S
    for i, ti in enumerate(t):
        if ti >= next_t:
            pick.append(i)
            next_t = ti + S
    nees = np.array([e[i] @ np.linalg.solve(c[i], e[i]) for i in pick])
    n = nees.size
    lo, hi = chi2.ppf(0.005, 2 * n) / n, chi2.ppf(0.995, 2 * n) / n
    assert lo <= nees.mean() <= hi, (nees.mean(), lo, hi)
    rmse = math.sqrt(float(np.mean(np.sum(e * e, axis=1))))
    assert rmse < 0.25
    assert comp.fusion.fix_counts["relocalization"]["rejected"] <= 1
    assert comp.fusion.counts["steps_calibrated"] > 50


def test_planted_outlier_fixes_are_gated(sim_demo: Path, driver: Drive, truth_of: Truth) -> None:
    comp = fusion()
    src = TruthFixSource({"topic": "/marker_locator/fix", "period_s": 2.0, "sigma_m": 0.1,
                          "yaw_sigma_deg": 2.0, "outlier_every": 5, "outlier_m": 2.0,
                          "seed": 4})
    outs = driver([comp, src], sim_demo / "input")
    counts = comp.fusion.fix_counts["marker_locator"]
    assert len(src.outliers) >= 7
    assert counts["rejected"] == len(src.outliers)
    assert counts["reacquired"] == 0
    _, e, _ = errors(outs, truth_of(sim_demo / "input"))
    assert float(np.max(np.linalg.norm(e[100:], axis=1))) < 0.6


def test_each_source_has_its_own_gate(sim_demo: Path, driver: Drive) -> None:
    """One fix offset so that its Mahalanobis distance lies between the default gate and
    a permissive one: the relocalization gate rejects it, the plane-matcher gate (set
    permissive) accepts it."""
    comp = fusion(gate_prob_plane_matcher=1.0 - 1e-9, fix_correlation_time_s=0.0)
    src = TruthFixSource({"period_s": 3.0, "sigma_m": 0.05, "seed": 5})
    driver([comp, src], sim_demo / "input", stop_s=30.0)
    f = comp.fusion
    thr_r = chi2.ppf(f.gates["relocalization"], 2)
    thr_p = chi2.ppf(f.gates["plane_matcher"], 2)
    assert thr_p > thr_r
    cov = np.diag([0.05**2, 0.05**2, 0.1, 1e6, 1e6, 1e6])
    now = (f.t_ns or 0) + S // 10
    s_xx = float(f.P[0, 0]) + 0.05**2 + f.config.fix_min_sigma_m**2
    off = math.sqrt(0.5 * (thr_r + thr_p) * s_xx)
    p = f.x[:2].copy()
    m = msgs.pose_with_covariance_stamped(now, "map", (p[0] + off, p[1], 0.0), (0, 0, 0, 1), cov)
    r1 = f.fix("relocalization", comp_fix(m, now), None, 0.0, now, True)
    r2 = f.fix("plane_matcher", comp_fix(m, now), None, 0.0, now, True)
    assert r1.status == "rejected" and thr_r < r1.d2 < thr_p
    assert r2.status == "accepted"


def test_nothing_published_before_the_first_fix(sim_demo: Path, driver: Drive) -> None:
    comp = fusion()
    src = TruthFixSource({"period_s": 3.0, "start_s": 40.0, "seed": 6})
    outs = driver([comp, src], sim_demo / "input")
    first_fix = min(t for t, o in outs if o.topic == "/relocalization/fix")
    loc = [t for t, o in outs if o.topic in ("/localization/odom", "/localization/map_to_odom")]
    assert loc and min(loc) >= first_fix
    # PDR runs from the start regardless
    assert min(t for t, o in outs if o.topic == "/pdr/steps") < first_fix
    diag = [o.msg for t, o in outs if o.topic == "/diagnostics" and t < first_fix]
    waiting = [s for d in diag for s in d.status if s.name == "pdr_fusion: filter"]
    assert waiting and "waiting for the first accepted fix" in waiting[-1].message


def _status(outs: list[tuple[int, Any]], t0: int, t1: int, name: str) -> list[Any]:
    return [s for t, o in outs if o.topic == "/diagnostics" and t0 <= t <= t1
            for s in o.msg.status if s.name == name]


def test_vio_timeout_pdr_fallback_and_recovery(sim_demo: Path, driver: Drive,
                                               truth_of: Truth) -> None:
    comp = fusion()
    src = TruthFixSource({"period_s": 4.0, "sigma_m": 0.1, "stop_s": 35.0, "seed": 7})
    again = TruthFixSource({"period_s": 4.0, "sigma_m": 0.1, "start_s": 66.0, "seed": 8})

    def skip(topic: str, t: int) -> bool:
        return topic == "/vio/odom" and 40 * S <= t < 60 * S

    outs = driver([comp, src, again], sim_demo / "input", skip=skip)
    t0 = min(t for t, _ in outs)
    stale = _status(outs, t0 + 42 * S, t0 + 58 * S, "pdr_fusion: /vio/odom")
    assert stale and all(diagnostic_level(s) == STALE for s in stale)
    assert "stale" in stale[-1].message
    mode = _status(outs, t0 + 42 * S, t0 + 58 * S, "pdr_fusion: filter")
    assert "PDR" in mode[-1].message
    back = _status(outs, t0 + 62 * S, t0 + 90 * S, "pdr_fusion: /vio/odom")
    assert back and all(diagnostic_level(s) == 0 for s in back)
    assert "VIO" in _status(outs, t0 + 62 * S, t0 + 90 * S, "pdr_fusion: filter")[-1].message
    # the covariance grows while VIO is missing (no fixes after 35 s), odometry continues
    t, e, c = errors(outs, truth_of(sim_demo / "input"))
    rel = t - t0
    gap = (rel >= 40 * S) & (rel < 60 * S)
    assert gap.sum() > 100  # published at the tick / step rate through the gap
    sig = np.sqrt(c[:, 0, 0] + c[:, 1, 1])
    i40 = int(np.argmax(rel >= 40 * S))
    i59 = int(np.argmax(rel >= 59 * S))
    assert sig[i59] > 2.0 * sig[i40]
    err = np.linalg.norm(e, axis=1)
    assert err[gap].max() < 4.0  # PDR over ~24 m of walking, 6 checkpoint stops
    # after VIO and the fixes return (66 s, every 4 s), the filter recovers: at once if the
    # first fix passes the gate, at the latest when `reacquire_after_rejections` of them
    # agreed (PDR's error after the 20 s gap is ~2.5 m, at the gate's edge: 3.5 sigma)
    assert comp.fusion.counts["vio_gaps"] == 1
    n_re = comp.config["reacquire_after_rejections"]
    late = rel > (66 + 4 * (n_re - 1) + 2) * S
    assert float(np.max(err[late])) < 0.5
    nees = np.array([e[i] @ np.linalg.solve(c[i], e[i]) for i in np.nonzero(late)[0][::30]])
    assert float(np.mean(nees)) < 6.0


def test_all_inputs_stale_blind_growth(sim_demo: Path, driver: Drive) -> None:
    comp = fusion()
    src = TruthFixSource({"period_s": 3.0, "stop_s": 30.0, "seed": 8})

    def skip(topic: str, t: int) -> bool:
        return topic != "/ground_truth/pose" and 35 * S <= t < 45 * S

    outs = driver([comp, src], sim_demo / "input", skip=skip)
    t0 = min(t for t, _ in outs)
    names = {s.name for s in _status(outs, t0 + 40 * S, t0 + 44 * S, "pdr_fusion: /imu/data")}
    assert names
    imu = _status(outs, t0 + 40 * S, t0 + 44 * S, "pdr_fusion: /imu/data")
    assert all(diagnostic_level(s) == STALE for s in imu)
    filt = _status(outs, t0 + 40 * S, t0 + 44 * S, "pdr_fusion: filter")
    assert "no motion input" in filt[-1].message
    loc = [(t, xy_cov(o.msg)[1]) for t, o in outs if o.topic == "/localization/odom"]
    blind = [c for t, c in loc if t0 + 36 * S <= t < t0 + 45 * S]
    assert len(blind) > 50  # still published at the tick rate, with a growing covariance
    assert math.sqrt(blind[-1][0, 0]) > 3.0 * math.sqrt(blind[0][0, 0])
    assert math.sqrt(blind[-1][0, 0]) > 2.0


def test_vio_jump_is_absorbed(sim_demo: Path, driver: Drive, truth_of: Truth) -> None:
    """At 50 s the odom frame jumps by 1.5 m and 20 deg (a relocalising AR session)."""
    comp = fusion()
    src = TruthFixSource({"period_s": 5.0, "sigma_m": 0.1, "stop_s": 45.0, "seed": 9})
    th = math.radians(20.0)

    def edit(topic: str, t: int, msg: Any) -> Any:
        if topic != "/vio/odom" or t < 50 * S:
            return msg
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        c, s = math.cos(th), math.sin(th)
        pos = (c * p.x - s * p.y + 1.5, s * p.x + c * p.y, p.z)
        qz = (0.0, 0.0, math.sin(th / 2), math.cos(th / 2))
        x, y, z, w = q.x, q.y, q.z, q.w
        qq = (  # qz * q
            qz[3] * x - qz[2] * y,
            qz[3] * y + qz[2] * x,
            qz[3] * z + qz[2] * w,
            qz[3] * w - qz[2] * z,
        )
        cov = np.asarray(msg.pose.covariance)
        return msgs.odometry(msgs.stamp_to_ns(msg.header.stamp), "odom", "base_link", pos, qq,
                             cov)

    outs = driver([comp, src], sim_demo / "input", edit=edit)
    assert comp.fusion.counts["vio_jumps"] == 1
    truth = truth_of(sim_demo / "input")
    t, e, _ = errors(outs, truth)
    rel = t - int(truth[0][0])  # since the recording's start, as `edit` counts
    after = (rel > 51 * S) & (rel < 60 * S)  # the 9 s after the jump
    assert after.sum() > 100
    assert float(np.max(np.linalg.norm(e[after], axis=1))) < 1.0


def test_late_fix_is_moved_by_the_motion_since(sim_demo: Path, driver: Drive,
                                               truth_of: Truth) -> None:
    """A fix stamped 1 s ago (while walking) is moved to now by the filter's own motion
    since then; one older than fix_max_age_s is dropped."""
    comp = fusion(fix_correlation_time_s=0.0)
    src = TruthFixSource({"period_s": 2.0, "sigma_m": 0.05, "seed": 10})
    t_gt, xy = truth_of(sim_demo / "input")
    rel = (t_gt - t_gt[0]) / S
    walking = [r for k, r in enumerate(rel) if 40 < r < 85 and k >= 30
               and np.linalg.norm(xy[k] - xy[k - 30]) > 1.0]
    driver([comp, src], sim_demo / "input", stop_s=float(walking[0]))
    f = comp.fusion
    p_now = f.x[:2].copy()
    now = f.t_ns or 0
    hist_t = [h[0] for h in f.pos_hist]
    i = int(np.searchsorted(hist_t, now - S))
    t_old = hist_t[i]
    p_old = np.array(f.pos_hist[i][1:])
    moved = float(np.linalg.norm(p_now - p_old))
    cov = np.diag([0.05**2, 0.05**2, 0.1, 1e6, 1e6, 1e6])
    fix = msgs.pose_with_covariance_stamped(t_old, "map", (p_old[0], p_old[1], 0.0),
                                            (0, 0, 0, 1), cov)
    res = f.fix("relocalization", comp_fix(fix, t_old), None, 0.0, now, True)
    assert moved > 0.3 and res.status == "accepted" and res.d2 < 5.0
    # the same fix taken as if it were from now would be far off
    res_now = f.fix("relocalization", comp_fix(fix, now), None, 0.0, now, True)
    assert res_now.d2 > 10.0 * max(res.d2, 0.1)
    stale = f.fix("relocalization", comp_fix(fix, now - 10 * S), None, 0.0, now, True)
    assert stale.status == "dropped"


def comp_fix(msg: Any, t: int) -> Any:
    from pdr_fusion.adapters import fix_from_msg

    fx, _ = fix_from_msg(t, msg)
    assert fx is not None
    return fx


def test_nan_and_out_of_order_messages_are_dropped_and_counted() -> None:
    comp = fusion()
    t = 1_700_000_000 * S
    cov3 = np.eye(3) * 1e-4
    good = msgs.imu(t, "base_link", (0.0, 0.0, 9.81), (0.0, 0.0, 0.0), cov3, cov3)
    nan = msgs.imu(t + 10_000_000, "base_link", (math.nan, 0.0, 9.81), (0.0, 0.0, 0.0), cov3, cov3)
    assert comp.handle("/imu/data", t, good) == []
    comp.handle("/imu/data", t + 10_000_000, nan)
    comp.handle("/imu/data", t, good)  # same stamp again
    comp.handle("/imu/data", t - 5, good)  # older
    mag = msgs.magnetic_field(t + 20_000_000, "base_link", (math.inf, 0.0, 0.0), cov3)
    comp.handle("/imu/mag", t + 20_000_000, mag)
    odo = msgs.odometry(t, "odom", "base_link", (0.0, math.nan, 0.0), (0, 0, 0, 1), np.eye(6))
    comp.handle("/vio/odom", t, odo)
    bad_cov = msgs.pose_with_covariance_stamped(t, "map", (1.0, 2.0, 0.0), (0, 0, 0, 1),
                                                np.zeros((6, 6)))
    comp.handle("/marker_locator/fix", t, bad_cov)
    d = comp.counters.dropped
    assert d["/imu/data:invalid"] == 1
    assert d["/imu/data:out_of_order"] == 2
    assert d["/imu/mag:invalid"] == 1
    assert d["/vio/odom:invalid"] == 1
    assert d["/marker_locator/fix:invalid"] == 1
    assert comp.counters.received["/imu/data"] == 4
    diag = comp.tick(t + S)
    arr = [o.msg for o in diag if o.topic == "/diagnostics"][0]
    imu = [s for s in arr.status if s.name == "pdr_fusion: /imu/data"][0]
    values = {kv.key: kv.value for kv in imu.values}
    assert values["dropped_invalid"] == "1" and values["dropped_out_of_order"] == "2"
    assert not comp.fusion.initialized


@pytest.mark.parametrize("declination", [0.0, 3.5])
def test_imu_only_with_a_known_start(sim_demo: Path, driver: Drive, truth_of: Truth,
                                     declination: float) -> None:
    """No VIO, one fix at the start: PDR alone carries the position, with a covariance
    that keeps up with its error."""
    comp = fusion(magnetic_declination_deg=declination)
    comp.inputs = {k: v for k, v in comp.inputs.items() if k != "/vio/odom"}
    src = TruthFixSource({"only_first": True, "start_s": 2.0, "yaw_sigma_deg": 1.0, "seed": 11})
    outs = driver([comp, src], sim_demo / "input")
    t, e, c = errors(outs, truth_of(sim_demo / "input"))
    assert t.size > 300
    err = np.linalg.norm(e, axis=1)
    sig = np.sqrt(c[:, 0, 0] + c[:, 1, 1])
    # honest: the error stays within 3 sigma nearly everywhere
    assert float(np.mean(err < 3.0 * sig)) > 0.95
    assert comp.fusion.counts["steps_predicted"] > 80


@pytest.mark.parametrize("bias_sigma_m", [0.2, 0.0])
def test_a_biased_plane_source_is_learnt_as_its_offset(
        sim_demo: Path, driver: Drive, truth_of: Truth, bias_sigma_m: float) -> None:
    """Plane fixes at 2 Hz all 0.4 m off (reporting 5 cm), unbiased marker fixes every 8 s:
    with the plane offset a state, the filter learns it from the markers and the position
    stays near the truth; with plane fixes taken as independent (sigma 0), it follows them."""
    comp = fusion(plane_bias_sigma_m=bias_sigma_m)
    planes = TruthFixSource({"topic": "/plane_matcher/fix", "period_s": 0.5, "sigma_m": 0.05,
                             "yaw_sigma_deg": 0.0, "offset_x_m": 0.4, "seed": 5})
    markers = TruthFixSource({"topic": "/marker_locator/fix", "period_s": 8.0, "sigma_m": 0.05,
                              "yaw_sigma_deg": 2.0, "seed": 6})
    outs = driver([comp, planes, markers], sim_demo / "input")
    t, e, _ = errors(outs, truth_of(sim_demo / "input"))
    late = t >= t[0] + 60 * S
    assert int(late.sum()) > 500
    mean_ex = float(np.mean(e[late, 0]))
    if bias_sigma_m > 0.0:
        assert abs(mean_ex) < 0.15, mean_ex
        assert float(comp.fusion.x[6]) == pytest.approx(0.4, abs=0.15)
    else:
        assert mean_ex > 0.25, mean_ex


def test_vio_sample_outputs_are_published_at_its_arrival(sim_demo: Path, driver: Drive) -> None:
    """`peek` (ahead of the node's reorder window) publishes both /localization/odom and
    /localization/map_to_odom for a VIO sample; `handle` of the same sample then publishes
    neither again, and the correction and position peek gave are the ones the filter holds
    after the sample (a VIO delta moves p and p_vio together, plus the drift v |d|)."""
    from indoorloc_core import bagio

    comp = fusion()
    src = TruthFixSource({"period_s": 2.0, "sigma_m": 0.1, "yaw_sigma_deg": 2.0, "seed": 4})
    driver([comp, src], sim_demo / "input", stop_s=30.0)
    assert comp.fusion.initialized
    last = comp.state["/vio/odom"].last_ns
    assert last is not None
    m = next(m for m in bagio.iter_messages(sim_demo / "input", {"/vio/odom"})
             if m.stamp_ns > last)
    peeked = comp.peek(m.topic, m.stamp_ns, m.msg)
    assert sorted(o.topic for o in peeked) == ["/localization/map_to_odom", "/localization/odom"]
    handled = comp.handle(m.topic, m.stamp_ns, m.msg)
    assert not any(o.topic.startswith("/localization/") for o in handled)
    tf = next(o.msg for o in peeked if o.topic == "/localization/map_to_odom")
    after = comp.fusion.map_to_odom()
    assert after is not None
    t = tf.transform.translation
    assert (t.x, t.y) == pytest.approx(after[:2], abs=1e-9)
    # and the pose is the one at this sample, not at the one before
    odom = next(o.msg for o in peeked if o.topic == "/localization/odom")
    p = odom.pose.pose.position
    assert (p.x, p.y) == pytest.approx((comp.fusion.x[0], comp.fusion.x[1]), abs=1e-9)


def test_samples_peeked_ahead_of_the_window_are_published_once(sim_demo: Path,
                                                                driver: Drive) -> None:
    """Live, several VIO samples are peeked before the first of them is handled (the node's
    reorder window): each sample's outputs are published exactly once."""
    from indoorloc_core import bagio

    comp = fusion()
    src = TruthFixSource({"period_s": 2.0, "sigma_m": 0.1, "yaw_sigma_deg": 2.0, "seed": 4})
    driver([comp, src], sim_demo / "input", stop_s=30.0)
    last = comp.state["/vio/odom"].last_ns
    assert last is not None
    batch = [m for m in bagio.iter_messages(sim_demo / "input", {"/vio/odom"})
             if m.stamp_ns > last][:3]
    outs = [o for m in batch for o in comp.peek(m.topic, m.stamp_ns, m.msg)]
    outs += [o for m in batch for o in comp.handle(m.topic, m.stamp_ns, m.msg)]
    for topic in ("/localization/odom", "/localization/map_to_odom"):
        stamps = [o.msg.header.stamp for o in outs if o.topic == topic]
        assert len(stamps) == len(batch), topic


def test_reacquiring_from_plane_fixes_restarts_with_their_offset_uncertainty() -> None:
    """A restart from the plane matcher's fixes (the filter started from another source)
    takes the position from fixes that carry the offset b: var(p) includes var(b), and p
    and b are anti-correlated, as when the filter first starts from a plane fix."""
    import numpy as np_

    from pdr_fusion.fusion import BX, PX, Fix, FusionConfig, FusionFilter, VioPose

    cfg = FusionConfig()
    f = FusionFilter(cfg)

    def vio(t_s: float) -> None:
        f.vio(VioPose(int(t_s * S), 0.0, 0.0, 0.0, 0.0, 0.0, 0.01), None, False)

    def fix(source: str, t_s: float, x: float) -> str:
        fx = Fix(int(t_s * S), x, 0.0, 0.0, 0.0, np_.eye(2) * 0.05**2,
                 math.radians(1.0) ** 2, math.inf)
        return f.fix(source, fx, None, 0.0, int(t_s * S), False).status

    vio(0.0)
    assert fix("relocalization", 0.0, 0.0) == "initialized"
    assert f.P[PX, BX] == 0.0
    statuses = []
    t = 20.0
    for k in range(cfg.reacquire_after_rejections):
        vio(t)
        if k == cfg.reacquire_after_rejections - 1:
            # an independent source agrees with them (a restart needs its confirmation)
            assert fix("relocalization", t - 0.1, 5.0) == "rejected"
        statuses.append(fix("plane_matcher", t, 5.0))  # plane fixes 5 m away, agreeing
        t += 0.5
    assert statuses[-1] == "reacquired", statuses
    assert f.x[PX] == pytest.approx(5.0)
    assert f.P[PX, BX] == pytest.approx(-cfg.plane_bias_sigma_m**2)
    assert f.P[PX, PX] >= cfg.plane_bias_sigma_m**2


def test_magnetometer_ahead_of_the_imu_waits_for_it() -> None:
    """Live, /imu/mag can be handled before /imu/data samples stamped earlier (two topics,
    one reorder window): the component hands each magnetometer sample to the heading
    filter once the IMU has passed its stamp (`wait_for`), so the heading is the same as
    with the streams merged in stamp order. Feeding the mag samples 0.2 s early (a burst
    of IMU late) gives the same heading, sample for sample."""
    rng = np.random.default_rng(8)
    dt = 0.01
    n = 3000
    g = 9.80665
    field = np.array([0.0, 22e-6, -43e-6])
    t_ns = (np.arange(n) * dt * 1e9).astype(np.int64) + 5_000_000  # mag/IMU stamps differ
    rate = 0.3 * np.sin(np.arange(n) * dt * 0.5)
    yaw = np.cumsum(rate) * dt
    imus = [msgs.imu(int(t), "base_link",
                     (0.05 * rng.standard_normal(), 0.05 * rng.standard_normal(), g),
                     (0.0, 0.0, float(r + 1e-3 * rng.standard_normal())),
                     np.eye(3) * 1e-3, np.eye(3) * 1e-6) for t, r in zip(t_ns, rate)]
    mags = []
    for k in range(0, n, 2):
        c, s = math.cos(yaw[k]), math.sin(yaw[k])
        tm = int(t_ns[k]) + 3_000_000
        mags.append((tm, msgs.magnetic_field(
            tm, "base_link", (c * field[0] + s * field[1], -s * field[0] + c * field[1],
                              field[2]), np.eye(3) * 1e-14)))

    def run(lead_ns: int) -> list[float]:
        comp = fusion()
        events = [(int(t), 0, i) for i, t in enumerate(t_ns)]
        events += [(t - lead_ns, 1, j) for j, (t, _) in enumerate(mags)]  # arrival order
        events.sort()
        psi = []
        for _, kind, i in events:
            if kind == 0:
                comp.receive("/imu/data", int(t_ns[i]), imus[i])
                h = comp.pdr.heading
                psi.append(h.psi if h.initialized else math.nan)
            else:
                comp.receive("/imu/mag", *mags[i])
        return psi

    in_order, early = run(0), run(200_000_000)
    assert sum(math.isfinite(p) for p in in_order) > 2000
    assert np.allclose(in_order, early, equal_nan=True, atol=1e-12)


def test_vio_scale_error_is_learnt_and_carried_through_a_fix_gap() -> None:
    """VIO that measures 3 % short (a scale error: off by a vector per metre walked),
    walking straight in four directions: with a fix a second for 60 s the filter learns it
    as v, and over the next 15 m without fixes it keeps correcting the VIO displacement
    with it (v decays with its correlation time, so part of it only). The error at the end
    is within the filter's own 3 sigma, and on average well under what the same filter
    without the state (`vio_drift_sigma: 0`) has, which lets the whole drift through."""
    from pdr_fusion.fusion import PX, PY, VX, VY, Fix, FusionConfig, FusionFilter, VioPose

    def run(cfg: FusionConfig, heading: float) -> tuple[FusionFilter, np.ndarray, np.ndarray]:
        u = np.array([math.cos(heading), math.sin(heading)])
        drift = 0.03 * u  # per metre walked, what VIO misses
        f = FusionFilter(cfg)
        v_learnt = np.zeros(2)
        rng = np.random.default_rng(5)
        speed, dt = 1.0, 0.1  # 1 m/s, VIO at 10 Hz
        odom, true = np.zeros(2), np.zeros(2)
        for k in range(751):
            t_s = k * dt
            if k:
                true = true + speed * dt * u
                odom = odom + speed * dt * (u - drift)
            f.vio(VioPose(int(t_s * 1e9), float(odom[0]), float(odom[1]), 0.0, heading,
                          heading, 0.01), None, False)
            if k % 10 == 0 and t_s <= 60.0:  # a fix a second for 60 s, then none for 15 s
                z = true + rng.normal(0.0, 0.05, 2)
                fx = Fix(int(t_s * 1e9), float(z[0]), float(z[1]), 0.0, heading,
                         np.eye(2) * 0.05**2, math.radians(1.0) ** 2, math.inf)
                f.fix("marker_locator", fx, None, 0.0, int(t_s * 1e9), False)
                v_learnt = np.array([f.x[VX], f.x[VY]])
        return f, float(v_learnt @ drift / (drift @ drift)), np.array([f.x[PX], f.x[PY]]) - true

    ratios = []
    for heading_deg in (0.0, 90.0, 200.0, -110.0):
        heading = math.radians(heading_deg)
        f, learnt, err = run(FusionConfig(), heading)
        assert 0.3 <= learnt <= 1.2, (heading_deg, learnt)  # shrunk by its prior
        cov = f.P[np.ix_([PX, PY], [PX, PY])]
        assert float(err @ np.linalg.solve(cov, err)) < chi2.ppf(0.997, 2)
        _, _, err0 = run(FusionConfig(vio_drift_sigma=0.0), heading)
        assert float(np.hypot(*err0)) > 0.8 * 15.0 * 0.03  # all of the drift
        ratios.append(float(np.hypot(*err) / np.hypot(*err0)))
    assert max(ratios) < 0.95 and float(np.mean(ratios)) < 0.75, ratios
