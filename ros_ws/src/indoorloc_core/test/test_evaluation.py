"""Tests of the scorer (indoorloc_core.evaluation) on small seeded synthetic recordings."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from indoorloc_core import msgs
from indoorloc_core.bagio import BagWriter
from indoorloc_core.errors import BagError
from indoorloc_core.evaluation import (
    BASELINE_KEY,
    Track2D,
    coverage,
    evaluate,
    format_table,
    sample_track,
)
from indoorloc_core.geometry import (
    quat_from_yaw,
    se2_matrix,
    se2_params,
    yaw_from_quat,
    yaw_from_quats,
)

NS = 1_000_000_000
T0 = 1_700_000_000 * NS
COV = np.eye(6) * 0.01

Item = tuple[str, int, Any]


# --------------------------------------------------------------------------- helpers
def walk(
    n: int = 101, rate_hz: float = 10.0, curved: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps (ns), positions (n, 2) and yaw of a walk; straight at 1.118 m/s unless curved."""
    s = np.arange(n) / rate_hz
    t = T0 + np.arange(n, dtype=np.int64) * int(round(NS / rate_hz))
    if curved:
        xy = np.stack([2.0 + s, 1.0 + 2.0 * np.sin(0.4 * s)], axis=1)
        yaw = np.arctan2(0.8 * np.cos(0.4 * s), np.ones_like(s))
    else:
        xy = np.stack([1.0 + s, 2.0 + 0.5 * s], axis=1)
        yaw = np.full(n, math.atan2(0.5, 1.0))
    return t, xy, yaw


def truth_items(t: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> list[Item]:
    return [
        (
            "/ground_truth/pose",
            int(ti),
            msgs.pose_stamped(
                int(ti), "map", (float(p[0]), float(p[1]), 1.4), quat_from_yaw(float(a))
            ),
        )
        for ti, p, a in zip(t, xy, yaw)
    ]


def odom_items(
    topic: str, t: np.ndarray, xy: np.ndarray, yaw: np.ndarray, frame: str = "map"
) -> list[Item]:
    return [
        (
            topic,
            int(ti),
            msgs.odometry(
                int(ti),
                frame,
                "base_link",
                (float(p[0]), float(p[1]), 0.0),
                quat_from_yaw(float(a)),
                COV,
            ),
        )
        for ti, p, a in zip(t, xy, yaw)
    ]


def fix_items(topic: str, t: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> list[Item]:
    return [
        (
            topic,
            int(ti),
            msgs.pose_with_covariance_stamped(
                int(ti), "map", (float(p[0]), float(p[1]), 0.0), quat_from_yaw(float(a)), COV
            ),
        )
        for ti, p, a in zip(t, xy, yaw)
    ]


def checkpoint_items(t: Iterable[int], xy: Iterable[Iterable[float]]) -> list[Item]:
    return [
        (
            "/ground_truth/checkpoint",
            int(ti),
            msgs.point_stamped(int(ti), "map", (*(float(v) for v in p), 0.0)),
        )
        for ti, p in zip(t, xy)
    ]


def write_bag(path: Path, items: Iterable[Item]) -> Path:
    with BagWriter(path) as w:
        for topic, stamp, msg in sorted(items, key=lambda i: i[1]):
            w.write(topic, stamp, msg)
    return path


def se2_apply(m: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hand reference: each pose through the 3x3 matrix m, one at a time."""
    out_xy, out_yaw = [], []
    for p, a in zip(xy, yaw):
        x, y, th = se2_params(m @ se2_matrix(float(p[0]), float(p[1]), float(a)))
        out_xy.append((x, y))
        out_yaw.append(th)
    return np.asarray(out_xy), np.asarray(out_yaw)


def src(metrics: dict[str, Any], key: str) -> dict[str, Any]:
    return metrics["sources"][key]  # type: ignore[no-any-return]


# --------------------------------------------------------------------------- core rules
def test_vectorised_yaw_matches_geometry() -> None:
    rng = np.random.default_rng(3)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    ref = [yaw_from_quat(*row) for row in q]
    assert np.allclose(yaw_from_quats(q), ref)


def test_sampling_interpolates_only_across_short_gaps() -> None:
    tr = Track2D(
        np.array([0, 1 * NS, 4 * NS], dtype=np.int64),
        np.array([[0.0, 0.0], [1.0, 0.0], [4.0, 0.0]]),
        np.array([math.radians(170.0), math.radians(-170.0), 0.0]),
    )
    q = np.array([-1, 0, NS // 2, 2 * NS, 2 * NS + 1, 5 * NS, 5 * NS + 1], dtype=np.int64)
    xy, yaw, ok = sample_track(tr, q, max_age_ns=NS)
    assert ok.tolist() == [False, True, True, True, False, True, False]
    assert xy[2, 0] == pytest.approx(0.5)  # interpolated
    assert math.degrees(abs(yaw[2])) == pytest.approx(180.0)  # along the shorter arc
    assert xy[3, 0] == pytest.approx(1.0)  # 1 -> 4 is 3 s apart: held, not interpolated
    xy_h, _, _ = sample_track(tr, q, max_age_ns=NS, interpolate=False)
    assert xy_h[2, 0] == pytest.approx(0.0)


def test_coverage_union_and_gap() -> None:
    t = np.array([0, NS // 2, 4 * NS, 9 * NS], dtype=np.int64)
    covered, gap = coverage(t, 0, 10 * NS, NS)
    assert covered == pytest.approx(1.5 + 1.0 + 1.0)
    assert gap == pytest.approx(4.0)


# --------------------------------------------------------------------------- scoring
def test_perfect_estimate_scores_zero(tmp_path: Path) -> None:
    t, xy, yaw = walk(curved=True)
    ck_t = t[[10, 50, 90]]
    truth = write_bag(
        tmp_path / "in",
        truth_items(t, xy, yaw)
        + odom_items("/vio/odom", t, xy, yaw, "odom")
        + checkpoint_items(ck_t, xy[[10, 50, 90]]),
    )
    out = write_bag(tmp_path / "out", odom_items("/localization/odom", t, xy, yaw))
    m = evaluate(out, truth)
    for key in (BASELINE_KEY, "/localization/odom"):
        s = src(m, key)
        for stat in ("rmse", "median", "p95", "max"):
            assert s["position_error_m"][stat] == pytest.approx(0.0, abs=1e-6)
        assert s["heading_error_deg"]["rmse"] == pytest.approx(0.0, abs=1e-6)
        assert s["availability"] == pytest.approx(1.0)
        assert s["scored_samples"] == len(t)
        assert s["checkpoints"]["count"] == 3
        assert s["checkpoints"]["rmse_m"] == pytest.approx(0.0, abs=1e-6)


def test_constant_offset_scores_one_metre(tmp_path: Path) -> None:
    t, xy, yaw = walk(curved=True)
    truth = write_bag(tmp_path / "in", truth_items(t, xy, yaw))
    d = np.array([math.cos(0.7), math.sin(0.7)])  # 1 m in some direction
    out = write_bag(tmp_path / "out", odom_items("/localization/odom", t, xy + d, yaw))
    pe = src(evaluate(out, truth), "/localization/odom")["position_error_m"]
    assert pe["rmse"] == pytest.approx(1.0, abs=1e-4)
    assert pe["median"] == pytest.approx(1.0, abs=1e-4)
    assert pe["p95"] == pytest.approx(1.0, abs=1e-4)
    assert pe["max"] == pytest.approx(1.0, abs=1e-4)


def test_availability_with_gap(tmp_path: Path) -> None:
    t, xy, yaw = walk()  # 0 .. 10 s at 10 Hz
    s = (t - T0) / NS
    keep = (s <= 4.0) | (s >= 7.0)
    truth = write_bag(tmp_path / "in", truth_items(t, xy, yaw))
    out = write_bag(
        tmp_path / "out", odom_items("/localization/odom", t[keep], xy[keep], yaw[keep])
    )
    e = src(evaluate(out, truth, max_age_s=1.0), "/localization/odom")
    # covered: [0, 4 + 1] and [7, 10] -> 8 s of 10
    assert e["availability"] == pytest.approx(0.8)
    assert e["longest_gap_s"] == pytest.approx(2.0)
    # unavailable truth stamps: 5.1 .. 6.9 s
    assert e["scored_samples"] == len(t) - 19


def test_checkpoint_errors(tmp_path: Path) -> None:
    t, xy, yaw = walk()
    s = (t - T0) / NS
    keep = s <= 6.0
    v = np.array([1.0, 0.5])  # the walk's velocity
    ck_t = [T0 + 2 * NS, T0 + 4 * NS + NS // 20, T0 + 8 * NS]
    ck_xy = [
        [3.0, 3.0 + 0.5],  # truth(2 s) + (0, 0.5)
        list(np.array([1.0, 2.0]) + 4.05 * v),  # truth(4.05 s), between two estimates
        [9.0, 6.0],  # after the estimate ended (> max age): missed
    ]
    truth = write_bag(tmp_path / "in", truth_items(t, xy, yaw) + checkpoint_items(ck_t, ck_xy))
    out = write_bag(
        tmp_path / "out",
        odom_items("/localization/odom", t[keep], xy[keep] + [1.0, 0.0], yaw[keep]),
    )
    ck = src(evaluate(out, truth), "/localization/odom")["checkpoints"]
    e = np.array([math.hypot(1.0, 0.5), 1.0])
    assert (ck["total"], ck["count"], ck["missed"]) == (3, 2, 1)
    assert ck["rmse_m"] == pytest.approx(math.sqrt(np.mean(e**2)), abs=1e-4)
    assert ck["max_m"] == pytest.approx(e.max(), abs=1e-4)
    assert ck["p95_m"] == pytest.approx(float(np.percentile(e, 95)), abs=1e-4)
    assert [c["error_m"] for c in ck["list"]] == [
        pytest.approx(e[0], abs=1e-4),
        pytest.approx(e[1], abs=1e-4),
        None,
    ]
    assert ck["list"][1]["t_s"] == pytest.approx(4.05)


def test_heading_wraps_around(tmp_path: Path) -> None:
    t, xy, _ = walk()
    truth = write_bag(tmp_path / "in", truth_items(t, xy, np.full(len(t), math.radians(179))))
    out = write_bag(
        tmp_path / "out",
        odom_items("/localization/odom", t, xy, np.full(len(t), math.radians(-179))),
    )
    h = src(evaluate(out, truth), "/localization/odom")["heading_error_deg"]
    assert h["rmse"] == pytest.approx(2.0, abs=1e-3)
    assert h["max"] == pytest.approx(2.0, abs=1e-3)


def test_map_to_odom_is_composed_with_vio(tmp_path: Path) -> None:
    t, truth_xy, truth_yaw = walk()
    _, vio_xy, vio_yaw = walk(curved=True)
    tf_t = [T0 + 1 * NS + NS // 20, T0 + 5 * NS]  # 1.05 s, and exactly on a VIO stamp
    tf = [(2.0, 1.0, math.radians(30.0)), (-1.0, 3.0, math.radians(95.0))]
    items = truth_items(t, truth_xy, truth_yaw) + odom_items(
        "/vio/odom", t, vio_xy, vio_yaw, "odom"
    )
    out = write_bag(
        tmp_path / "out",
        [
            (
                "/localization/map_to_odom",
                ti,
                msgs.transform_stamped(ti, "map", "odom", (x, y, 0.3), quat_from_yaw(th)),
            )
            for ti, (x, y, th) in zip(tf_t, tf)
        ],
    )
    truth = write_bag(tmp_path / "in", items)
    e = src(evaluate(out, truth), "/localization/map_to_odom")

    # hand computation: latest transform at or before each VIO stamp, T_map_odom T_odom_base
    errs, dyaw = [], []
    for ti, p, a, g, ga in zip(t, vio_xy, vio_yaw, truth_xy, truth_yaw):
        cand = [k for k, tk in enumerate(tf_t) if tk <= ti]
        if not cand:
            continue
        x, y, th = tf[cand[-1]]
        cx, cy, cth = se2_params(se2_matrix(x, y, th) @ se2_matrix(p[0], p[1], a))
        errs.append(math.hypot(cx - g[0], cy - g[1]))
        dyaw.append(math.degrees(math.remainder(cth - ga, 2 * math.pi)))
    errs_a = np.asarray(errs)
    assert e["updates"] == 2
    assert e["scored_samples"] == len(errs)
    assert e["position_error_m"]["rmse"] == pytest.approx(math.sqrt(np.mean(errs_a**2)), abs=1e-4)
    assert e["position_error_m"]["max"] == pytest.approx(errs_a.max(), abs=1e-4)
    assert e["heading_error_deg"]["rmse"] == pytest.approx(
        math.sqrt(np.mean(np.square(dyaw))), abs=1e-3
    )
    assert e["availability"] == pytest.approx(0.89)  # composed poses from the 1.1 s VIO stamp


def test_raw_vio_baseline_is_anchored_at_its_first_pose(tmp_path: Path) -> None:
    t, xy, yaw = walk(curved=True)
    s = (t - T0) / NS
    a = se2_matrix(3.0, -2.0, math.radians(120.0))  # odom -> map, unknown to the scorer
    drift = np.where(s[:, None] >= 5.0, [0.0, 0.5], [0.0, 0.0])  # 0.5 m jump at 5 s
    vio_xy, vio_yaw = se2_apply(np.linalg.inv(a), xy + drift, yaw)
    truth = write_bag(
        tmp_path / "in",
        truth_items(t, xy, yaw) + odom_items("/vio/odom", t, vio_xy, vio_yaw, "odom"),
    )
    m = evaluate(None, truth)
    assert list(m["sources"]) == [BASELINE_KEY]
    b = src(m, BASELINE_KEY)
    assert b["aligned"] == "first_pose" and b["uses_truth"] is True
    assert "oracle" in b["label"]
    al = b["alignment"]
    assert al["translation_m"] == [pytest.approx(3.0, abs=1e-4), pytest.approx(-2.0, abs=1e-4)]
    assert al["rotation_deg"] == pytest.approx(120.0, abs=1e-3)
    n_after = int((s >= 5.0).sum())
    assert b["position_error_m"]["rmse"] == pytest.approx(
        0.5 * math.sqrt(n_after / len(t)), abs=1e-4
    )
    assert b["heading_error_deg"]["rmse"] == pytest.approx(0.0, abs=1e-4)


def test_outbag_without_output_topics_scores_baseline_only(tmp_path: Path) -> None:
    t, xy, yaw = walk()
    truth = write_bag(
        tmp_path / "in", truth_items(t, xy, yaw) + odom_items("/vio/odom", t, xy, yaw, "odom")
    )
    out = write_bag(tmp_path / "out", odom_items("/some/other", t, xy, yaw))
    m = evaluate(out, truth)
    assert list(m["sources"]) == [BASELINE_KEY]
    assert src(m, BASELINE_KEY)["position_error_m"]["rmse"] == pytest.approx(0.0, abs=1e-6)


def test_pdr_odom_is_aligned_at_its_start(tmp_path: Path) -> None:
    t, xy, yaw = walk(n=201, curved=True)
    a = se2_matrix(5.0, -3.0, math.radians(50.0))  # map -> pdr_odom
    p_xy, p_yaw = se2_apply(a, xy, yaw)
    truth = write_bag(tmp_path / "in", truth_items(t, xy, yaw))
    out = write_bag(tmp_path / "out", odom_items("/pdr/odom", t, p_xy, p_yaw, "pdr_odom"))
    e = src(evaluate(out, truth), "/pdr/odom")
    assert e["aligned"] == "start" and e["uses_truth"] is True
    assert e["alignment"]["method"] == "start_path"
    assert e["alignment"]["rotation_deg"] == pytest.approx(-50.0, abs=1e-3)
    assert e["alignment"]["path_used_m"] == pytest.approx(10.0, abs=0.2)
    assert e["position_error_m"]["max"] == pytest.approx(0.0, abs=1e-4)
    assert e["heading_error_deg"]["rmse"] == pytest.approx(0.0, abs=1e-3)


def test_interpolation_versus_hold(tmp_path: Path) -> None:
    t, xy, yaw = walk()
    v = math.hypot(1.0, 0.5)
    truth = write_bag(tmp_path / "in", truth_items(t, xy, yaw))
    # estimates on the same line, 50 ms after each truth stamp
    out = write_bag(
        tmp_path / "out",
        odom_items("/localization/odom", t + NS // 20, xy + 0.05 * np.array([1.0, 0.5]), yaw),
    )
    lin = src(evaluate(out, truth), "/localization/odom")
    hold = src(evaluate(out, truth, interpolate=False), "/localization/odom")
    assert lin["position_error_m"]["max"] == pytest.approx(0.0, abs=1e-4)
    assert hold["position_error_m"]["median"] == pytest.approx(0.05 * v, abs=1e-4)
    assert lin["scored_samples"] == hold["scored_samples"] == len(t) - 1  # none before 1st


def test_nan_samples_are_skipped_and_counted(tmp_path: Path) -> None:
    t, xy, yaw = walk()
    truth_xy = xy.copy()
    truth_xy[7] = np.nan
    truth = write_bag(
        tmp_path / "in", truth_items(t, truth_xy, yaw) + odom_items("/vio/odom", t, xy, yaw, "odom")
    )
    items = odom_items("/localization/odom", t, xy, yaw)
    bad_xy = xy.copy()
    bad_xy[[3, 40]] = np.nan
    items = [i for k, i in enumerate(items) if k not in (3, 40, 41)]
    items += odom_items("/localization/odom", t[[3, 40]], bad_xy[[3, 40]], yaw[[3, 40]])
    items.append(
        (
            "/localization/odom",
            int(t[41]),
            msgs.odometry(
                int(t[41]), "map", "base_link", (*xy[41], 0.0), (0.0, 0.0, 0.0, 0.0), COV
            ),
        )
    )
    items.append(
        (
            "/localization/map_to_odom",
            int(t[0]),
            msgs.transform_stamped(int(t[0]), "map", "odom", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
        )
    )
    items.append(
        (
            "/localization/map_to_odom",
            int(t[50]),
            msgs.transform_stamped(
                int(t[50]), "map", "odom", (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
            ),
        )
    )
    out = write_bag(tmp_path / "out", items)
    m = evaluate(out, truth)
    e = src(m, "/localization/odom")
    assert e["samples"] == len(t) and e["invalid_samples"] == 3
    assert e["position_error_m"]["max"] == pytest.approx(0.0, abs=1e-4)  # straight line
    tf = src(m, "/localization/map_to_odom")
    assert tf["updates"] == 1 and tf["invalid_samples"] == 1
    assert tf["position_error_m"]["max"] == pytest.approx(0.0, abs=1e-6)
    assert m["truth"]["invalid_samples"] == 1 and m["truth"]["samples"] == len(t) - 1
    assert any("invalid" in w for w in m["warnings"])
    json.dumps(m, allow_nan=False)  # no NaN leaks into the metrics


# --------------------------------------------------------------------------- bad input
def test_missing_ground_truth_names_recording_and_topic(tmp_path: Path) -> None:
    t, xy, yaw = walk(n=5)
    truth = write_bag(tmp_path / "in", odom_items("/vio/odom", t, xy, yaw, "odom"))
    with pytest.raises(BagError, match=re.escape(str(truth)) + ".*/ground_truth/pose"):
        evaluate(None, truth)


def test_wrong_output_type_is_a_one_line_error(tmp_path: Path) -> None:
    t, xy, yaw = walk(n=5)
    truth = write_bag(tmp_path / "in", truth_items(t, xy, yaw))
    out = write_bag(
        tmp_path / "out",
        [
            (
                "/localization/odom",
                int(ti),
                msgs.pose_stamped(int(ti), "map", (0, 0, 0), (0, 0, 0, 1)),
            )
            for ti in t
        ],
    )
    with pytest.raises(BagError, match="/localization/odom is geometry_msgs/msg/PoseStamped"):
        evaluate(out, truth)


# --------------------------------------------------------------------------- files
def test_all_sources_files_and_table(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    t, xy, yaw = walk(curved=True)
    noisy = xy + rng.normal(0.0, 0.05, xy.shape)
    walls = np.array([[0.0, -2.0, 14.0, -2.0], [0.0, 4.0, 14.0, 4.0]])
    truth = write_bag(
        tmp_path / "rec" / "in",
        truth_items(t, xy, yaw)
        + odom_items("/vio/odom", t, xy, yaw, "odom")
        + checkpoint_items(t[[20, 80]], xy[[20, 80]]),
    )
    (tmp_path / "rec" / "walls.csv").write_text(
        "x1,y1,x2,y2\n" + "\n".join(",".join(map(str, w)) for w in walls) + "\n"
    )
    items = odom_items("/localization/odom", t, noisy, yaw)
    items += fix_items("/plane_matcher/fix", t[::10], xy[::10], yaw[::10])
    items += fix_items("/marker_locator/fix", t[::25], xy[::25], yaw[::25])
    items += odom_items("/pdr/odom", t, xy, yaw, "pdr_odom")
    for topic in ("/localization/map_to_odom", "/plane_matcher/map_to_odom"):
        items.append(
            (
                topic,
                int(t[0]),
                msgs.transform_stamped(int(t[0]), "map", "odom", (0, 0, 0), (0, 0, 0, 1)),
            )
        )
    items += [
        ("/pdr/steps", int(ti), msgs.vector3_stamped(int(ti), "pdr_odom", (0.3, 0.4, 0)))
        for ti in t[5::14]
    ]
    out = write_bag(tmp_path / "out", items)
    said: list[str] = []
    m = evaluate(out, truth, tmp_path / "ev", progress=said.append)

    assert list(m["sources"]) == [
        BASELINE_KEY,
        "/localization/odom",
        "/localization/map_to_odom",
        "/plane_matcher/fix",
        "/plane_matcher/map_to_odom",
        "/marker_locator/fix",
        "/pdr/odom",
    ]
    keys = {tuple(s) for s in m["sources"].values()}
    assert len(keys) == 1  # stable keys: every source has the same fields
    pm = src(m, "/plane_matcher/fix")
    assert pm["fix_count"] == 11 and pm["fix_rate_hz"] == pytest.approx(1.1)
    assert pm["fix_error_m"]["rmse"] == pytest.approx(0.0, abs=1e-6)
    assert src(m, "/marker_locator/fix")["fix_count"] == 5
    assert src(m, "/plane_matcher/map_to_odom")["updates"] == 1
    assert m["pdr_steps"]["count"] == len(t[5::14])
    assert m["pdr_steps"]["distance_m"] == pytest.approx(0.5 * len(t[5::14]))
    assert m["walls"] == str(tmp_path / "rec" / "walls.csv")
    assert said

    ev = tmp_path / "ev"
    names = sorted(p.name for p in ev.iterdir())
    assert names == ["error_cdf.png", "error_vs_time.png", "metrics.json", "trajectories.png"]
    for png in ev.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    on_disk = json.loads((ev / "metrics.json").read_text())
    assert on_disk == m

    table = format_table(m)
    rows = table.splitlines()
    assert rows[0].startswith("source")
    for s in m["sources"].values():
        assert any(r.startswith(s["label"][:34]) for r in rows)
    assert "/pdr/steps:" in table
    data_rows = rows[2 : 2 + len(m["sources"])]
    assert len({r.index("%") for r in data_rows}) == 1  # fixed-width columns line up


# --------------------------------------------------------------------------- NEES
def _cov6(p2: np.ndarray) -> np.ndarray:
    c = np.eye(6) * 0.01
    c[:2, :2] = p2
    return c


def _hand_nees(e: np.ndarray, p: np.ndarray) -> np.ndarray:
    """One e' P^-1 e at a time, by solving P x = e."""
    return np.array([float(ei @ np.linalg.solve(pi, ei)) for ei, pi in zip(e, p)])


def test_position_nees_of_fixes_and_odometry_against_a_hand_computation(
    tmp_path: Path,
) -> None:
    rng = np.random.default_rng(11)
    t, xy, yaw = walk(curved=True)
    truth = write_bag(tmp_path / "in", truth_items(t, xy, yaw))
    k = np.arange(0, t.size, 4)
    # a different covariance per fix, with cross terms; errors of about its size and more
    a = rng.normal(size=(k.size, 2, 2))
    p = a @ a.transpose(0, 2, 1) * 0.02 + np.eye(2) * 0.001
    e = rng.normal(0.0, 0.3, (k.size, 2))
    p[3] = 0.0  # no usable covariance: skipped and counted, not a NaN
    items = [
        (
            "/marker_locator/fix",
            int(t[j]),
            msgs.pose_with_covariance_stamped(
                int(t[j]), "map", (*(xy[j] + e[i]), 0.0), quat_from_yaw(float(yaw[j])),
                _cov6(p[i]),
            ),
        )
        for i, j in enumerate(k)
    ]
    # the fused odometry: a constant offset with one anisotropic covariance
    po = np.array([[0.04, 0.01], [0.01, 0.09]])
    d = np.array([0.2, -0.1])
    items += [
        (
            "/localization/odom",
            int(ti),
            msgs.odometry(int(ti), "map", "base_link", (*(pi + d), 0.0),
                          quat_from_yaw(float(ai)), _cov6(po)),
        )
        for ti, pi, ai in zip(t, xy, yaw)
    ]
    m = evaluate(write_bag(tmp_path / "out", items), truth)

    keep = np.arange(k.size) != 3
    ref = _hand_nees(e[keep], p[keep])
    n = src(m, "/marker_locator/fix")["nees_position"]
    assert n["dim"] == 2 and n["count"] == keep.sum() and n["skipped"] == 1
    assert n["mean"] == pytest.approx(ref.mean(), abs=1e-3)
    assert n["median"] == pytest.approx(np.median(ref), abs=1e-3)
    assert n["in_95"] == pytest.approx(np.mean(ref <= -2.0 * math.log(0.05)), abs=1e-4)
    f = src(m, "/localization/odom")["nees_position"]
    assert f["count"] == t.size and f["skipped"] == 0
    assert f["mean"] == pytest.approx(float(d @ np.linalg.solve(po, d)), abs=1e-3)
    assert "NEES" in format_table(m)


def test_pose_nees_of_fixes_with_their_cross_terms_against_a_hand_computation(
    tmp_path: Path,
) -> None:
    """(x, y, yaw) NEES with the published position-yaw cross terms; a fix whose yaw
    variance says it has no heading is left out of it (but not of the position NEES)."""
    rng = np.random.default_rng(12)
    t, xy, yaw = walk(curved=True)
    truth = write_bag(tmp_path / "in", truth_items(t, xy, yaw))
    k = np.arange(0, t.size, 5)
    a = rng.normal(size=(k.size, 3, 3))
    p = a @ a.transpose(0, 2, 1) * 0.01 + np.eye(3) * 0.001
    e = rng.normal(0.0, 0.1, (k.size, 3))
    p[2, 2, 2], p[2, 0:2, 2], p[2, 2, 0:2] = 1e6, 0.0, 0.0  # no heading
    items = []
    for i, j in enumerate(k):
        c = np.eye(6) * 0.01
        c[np.ix_([0, 1, 5], [0, 1, 5])] = p[i]
        items.append(("/marker_locator/fix", int(t[j]), msgs.pose_with_covariance_stamped(
            int(t[j]), "map", (*(xy[j] + e[i, 0:2]), 0.0),
            quat_from_yaw(float(yaw[j] + e[i, 2])), c)))
    m = evaluate(write_bag(tmp_path / "out", items), truth)
    keep = np.arange(k.size) != 2
    ref = _hand_nees(e[keep], p[keep])
    n = src(m, "/marker_locator/fix")["nees_pose"]
    assert n["dim"] == 3 and n["count"] == keep.sum() and n["skipped"] == 0
    assert n["mean"] == pytest.approx(ref.mean(), rel=1e-3)
    assert n["in_95"] == pytest.approx(np.mean(ref <= 7.8147), abs=1e-4)
    assert src(m, "/marker_locator/fix")["nees_position"]["count"] == k.size


def test_pdr_odom_nees_turns_its_covariance_with_the_alignment(tmp_path: Path) -> None:
    t, xy, yaw = walk(curved=True)
    truth = write_bag(tmp_path / "in", truth_items(t, xy, yaw))
    # pdr_odom is the map turned by -90 deg: map = R(+90) pdr
    m_pdr = se2_matrix(0.0, 0.0, -math.pi / 2)
    p_xy, p_yaw = se2_apply(m_pdr, xy, yaw)
    d_map = np.array([0.0, 0.3])  # a constant error of 0.3 m north, in map
    d_pdr = np.array([0.3, 0.0])  # the same error seen in pdr_odom
    pc = np.diag([0.01, 0.25])  # pdr_odom: tight along x (= map's -y... north), loose along y
    items = [
        (
            "/pdr/odom",
            int(ti),
            msgs.odometry(int(ti), "pdr_odom", "base_link", (*(pi + (d_pdr if j else 0)), 0.0),
                          quat_from_yaw(float(ai)), _cov6(pc)),
        )
        for j, (ti, pi, ai) in enumerate(zip(t, p_xy, p_yaw))
    ]
    m = evaluate(write_bag(tmp_path / "out", items), truth)
    s = src(m, "/pdr/odom")
    al = s["alignment"]
    assert al["rotation_deg"] == pytest.approx(90.0, abs=5.0)
    # hand: the aligned track and the covariance turned by the reported rotation, R P R'
    th = math.radians(al["rotation_deg"])
    r = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    est = (p_xy + d_pdr) @ r.T + np.asarray(al["translation_m"])
    ref = _hand_nees((est - xy)[1:], np.repeat((r @ pc @ r.T)[None], t.size - 1, axis=0))
    n = s["nees_position"]
    assert n["median"] == pytest.approx(float(np.median(ref)), rel=0.01)
    # without the turn the same errors would score far off (the covariance is anisotropic)
    unturned = _hand_nees((est - xy)[1:], np.repeat(pc[None], t.size - 1, axis=0))
    assert abs(np.median(unturned) - n["median"]) > 0.5 * n["median"]
    assert np.linalg.norm(d_map) == pytest.approx(0.3)


def test_fused_error_at_each_source_s_own_stamps(tmp_path: Path) -> None:
    """The fused output is scored by its first sample after each fix (the first that could
    have used it), against the truth at that sample's stamp."""
    t, xy, yaw = walk(n=201)
    truth = write_bag(tmp_path / "in", truth_items(t, xy, yaw))
    # fused from sample 20 on, 0.1 m off east, 0.5 m at samples 101-109; and 0.9 m off at
    # each fix stamp 30, 40, ...: predictions the fix at that stamp corrects at once
    off = np.zeros((t.size, 2))
    off[:, 0] = 0.1
    off[101:110, 0] = 0.5
    k = np.arange(0, t.size, 10)
    off[k[k >= 30], 0] = 0.9
    j = np.arange(20, t.size)
    items = odom_items("/localization/odom", t[j], xy[j] + off[j], yaw[j])
    # plane fixes every 10 samples from sample 0, 0.2 m off north; the one at 100 is 0.4 m
    fe = np.full(k.size, 0.2)
    fe[k == 100] = 0.4
    items += fix_items(
        "/plane_matcher/fix", t[k], xy[k] + np.stack([np.zeros(k.size), fe], axis=1), yaw[k]
    )
    m = evaluate(write_bag(tmp_path / "out", items), truth)
    at = m["fused_at_source_stamps"]
    assert at["fused"] == "/localization/odom"
    c = at["sources"]["/plane_matcher/fix"]
    # the fix at 0 has no fused sample within the 1 s age after it (the first is sample 20,
    # 2 s later; the fix at 10 is answered by it), the fix at 200 none at all
    used = (k >= 10) & (k < 200)
    assert c["stamps"] == k.size and c["count"] == used.sum() and c["fused_missing"] == 2
    ferr = off[k[used] + 1, 0]
    assert c["fused"]["rmse"] == pytest.approx(float(np.sqrt(np.mean(ferr**2))), abs=1e-4)
    assert c["fused"]["max"] == pytest.approx(0.5, abs=1e-4)  # never the 0.9 m predictions
    assert c["source"]["rmse"] == pytest.approx(float(np.sqrt(np.mean(fe[used] ** 2))), abs=1e-4)
    assert c["source"]["max"] == pytest.approx(0.4, abs=1e-4)
    assert c["max_ratio"] == pytest.approx(0.5 / 0.4, abs=1e-3)
    assert f"at the {used.sum()} /plane_matcher/fix stamps" in format_table(m)


def test_error_memory_tells_a_bias_from_white_noise(tmp_path: Path) -> None:
    """Fixes 0.3 m off in one direction for the whole walk share all of their normalised
    error at every lag; independent 0.1 m noise shares about none of it; the yaw's RMS and
    normalised square against a hand computation."""
    t, xy, yaw = walk(n=601)
    truth = write_bag(tmp_path / "in", truth_items(t, xy, yaw))
    rng = np.random.default_rng(4)
    k = np.arange(0, t.size, 5)  # 2 Hz
    ey = rng.normal(0.0, math.radians(2.0), k.size)
    biased = xy[k] + np.array([0.3, 0.0])
    white = xy[k] + rng.normal(0.0, 0.1, (k.size, 2))
    items = fix_items("/plane_matcher/fix", t[k], biased, yaw[k] + ey)
    items += fix_items("/marker_locator/fix", t[k], white, yaw[k])
    m = evaluate(write_bag(tmp_path / "out", items), truth)
    pl = src(m, "/plane_matcher/fix")["error_memory"]
    mk = src(m, "/marker_locator/fix")["error_memory"]
    assert pl["lags_s"] == [1.0, 10.0, 30.0]
    assert pl["position_shared"] == pytest.approx([1.0, 1.0, 1.0], abs=1e-6)
    assert all(abs(v) < 0.2 for v in mk["position_shared"])
    assert pl["yaw_rmse_deg"] == pytest.approx(math.degrees(math.sqrt(np.mean(ey * ey))),
                                                abs=1e-3)
    var = float(COV[5, 5])  # fix_items' yaw variance
    assert pl["yaw_nees"] == pytest.approx(float(np.mean(ey * ey)) / var, rel=1e-3)
