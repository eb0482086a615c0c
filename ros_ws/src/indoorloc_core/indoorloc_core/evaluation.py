"""The scorer behind ``./indoorloc eval --bag OUTBAG --truth IN [--out DIR]`` (contract
section 4): compares the outputs of a run (contract section 3) with the ground truth of the
input recording (section 1) and writes ``metrics.json`` and PNG plots.

ROS-free: recordings are read through `bagio` (only the topics needed), everything else is
vectorised numpy. The definitions of every metric, the estimate-at-a-stamp rule, the
alignments and the raw-VIO baseline are in ``docs/evaluation.md``; in short:

* an estimate is scored at every ground-truth stamp; its value there is the linear
  interpolation of the two estimates that bracket the stamp when they are at most
  ``max_age_s`` apart, otherwise the latest estimate at or before the stamp if it is at most
  ``max_age_s`` old, otherwise there is none (``interpolate=False``: always the latter);
* ``/pdr/odom`` (frame ``pdr_odom``) is aligned to the truth at its start (``aligned:
  "start"``); ``raw VIO`` is ``/vio/odom`` anchored to the truth at its first pose (an oracle
  start); ``*/map_to_odom`` is scored as "VIO corrected by this transform";
* a topic that carries a covariance gets its position NEES (e' P^-1 e with the message's
  own x-y covariance, at its own stamps), and the fused output is also scored at each fix
  source's own stamps, beside that source (``fused_at_source_stamps``);
* every file is written under a temporary name and renamed into place.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .bagio import iter_messages
from .bagio import topics as bag_topics
from .errors import BagError, IndoorlocError, MapSourceError
from .fileio import atomic_write_bytes
from .geometry import se2_matrix, se2_params, wrap_angle, yaw_from_quats
from .mapsrc import load_walls
from .msgs import stamp_to_ns

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Progress = Callable[[str], None]

SCHEMA_VERSION = 1

ODOMETRY = "nav_msgs/msg/Odometry"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"

TRUTH_POSE_TOPIC = "/ground_truth/pose"
TRUTH_CHECKPOINT_TOPIC = "/ground_truth/checkpoint"
VIO_TOPIC = "/vio/odom"
PDR_STEPS_TOPIC = "/pdr/steps"
PDR_ODOM_TOPIC = "/pdr/odom"
BASELINE_KEY = "raw_vio"

#: the 95 % quantile of chi-square with 2 degrees of freedom, -2 ln(0.05): a consistent
#: 2D position covariance has 95 % of its NEES values below it
CHI2_2_95 = 5.991464547107979
#: the same with 3 degrees of freedom, for the (x, y, yaw) NEES of a fix with a heading
CHI2_3_95 = 7.814727903251178
#: a fix whose yaw variance is at least this (rad^2; sigma ~ 180 deg) carries no heading
YAW_UNKNOWN_RAD2 = math.pi ** 2
FUSED_TOPIC = "/localization/odom"
#: below this quaternion norm a sample's orientation is taken as invalid
_MIN_QUAT_NORM = 1e-9
#: the start alignment needs this much displacement (m) to estimate a rotation from the path
_MIN_ALIGN_DISPLACEMENT_M = 0.5
_NS = 1_000_000_000


@dataclass(frozen=True)
class SourceSpec:
    """One output topic of contract section 3 that the scorer knows how to score."""

    topic: str
    msgtype: str
    kind: str  # "odometry" | "fix" | "transform"
    frame_id: str  # the header frame the contract gives it
    label: str  # the row name in the table and the plots


OUTPUT_SOURCES: tuple[SourceSpec, ...] = (
    SourceSpec("/localization/odom", ODOMETRY, "odometry", "map", "/localization/odom"),
    SourceSpec(
        "/localization/map_to_odom",
        TRANSFORM_STAMPED,
        "transform",
        "map",
        "/localization/map_to_odom + VIO",
    ),
    SourceSpec("/plane_matcher/fix", POSE_COV_STAMPED, "fix", "map", "/plane_matcher/fix"),
    SourceSpec(
        "/plane_matcher/map_to_odom",
        TRANSFORM_STAMPED,
        "transform",
        "map",
        "/plane_matcher/map_to_odom + VIO",
    ),
    SourceSpec("/marker_locator/fix", POSE_COV_STAMPED, "fix", "map", "/marker_locator/fix"),
    SourceSpec(PDR_ODOM_TOPIC, ODOMETRY, "odometry", "pdr_odom", "/pdr/odom (start-aligned)"),
)
BASELINE_LABEL = "raw VIO (oracle start)"

_COLORS = {
    BASELINE_KEY: "tab:orange",
    "/localization/odom": "tab:blue",
    "/localization/map_to_odom": "tab:cyan",
    "/plane_matcher/fix": "tab:green",
    "/plane_matcher/map_to_odom": "tab:olive",
    "/marker_locator/fix": "tab:red",
    PDR_ODOM_TOPIC: "tab:purple",
}


# --------------------------------------------------------------------------- data
@dataclass(frozen=True)
class PoseSeries:
    """Valid 3D poses sorted by stamp; samples with a non-finite field or a zero quaternion
    have been dropped and counted in `invalid`."""

    t_ns: IntArray  # (N,) header stamps
    pos: FloatArray  # (N, 3)
    quat: FloatArray  # (N, 4) unit quaternions (x, y, z, w)
    invalid: int
    frames: frozenset[str]
    cov_xy: FloatArray | None = None  # (N, 2, 2) x-y block of the pose covariance, if any
    cov_yaw: FloatArray | None = None  # (N, 3): cov(x, yaw), cov(y, yaw), var(yaw), if any


@dataclass(frozen=True)
class Track2D:
    """A planar trajectory: stamps (ns, sorted), positions (N, 2) and yaw (rad)."""

    t_ns: IntArray
    xy: FloatArray
    yaw: FloatArray

    @property
    def size(self) -> int:
        return int(self.t_ns.size)


@dataclass(frozen=True)
class Checkpoints:
    """Surveyed points the device stood on, with their stamps."""

    t_ns: IntArray
    xy: FloatArray
    invalid: int


class _PoseRows:
    """Accumulates pose-carrying messages of one topic while a recording streams by."""

    def __init__(self) -> None:
        self.stamps: list[int] = []
        self.rows: list[tuple[float, float, float, float, float, float, float]] = []
        self.covs: list[tuple[float, float, float, float]] = []
        self.covs_yaw: list[tuple[float, float, float]] = []
        self.frames: set[str] = set()

    def add(self, msgtype: str, msg: Any) -> None:
        position, q = pose_parts(msgtype, msg)
        if msgtype in (ODOMETRY, POSE_COV_STAMPED):
            c = msg.pose.covariance  # 6x6 row-major over (x, y, z, roll, pitch, yaw)
            self.covs.append((float(c[0]), float(c[1]), float(c[6]), float(c[7])))
            self.covs_yaw.append((float(c[5]), float(c[11]), float(c[35])))
        self.stamps.append(stamp_to_ns(msg.header.stamp))
        self.rows.append(
            (
                float(position.x),
                float(position.y),
                float(position.z),
                float(q.x),
                float(q.y),
                float(q.z),
                float(q.w),
            )
        )
        self.frames.add(str(msg.header.frame_id))

    def series(self) -> PoseSeries:
        t = np.asarray(self.stamps, dtype=np.int64)
        a = np.asarray(self.rows, dtype=np.float64).reshape(-1, 7)
        qn = np.linalg.norm(a[:, 3:], axis=1)
        ok = np.isfinite(a).all(axis=1) & (qn > _MIN_QUAT_NORM)
        t, a, qn = t[ok], a[ok], qn[ok]
        order = np.argsort(t, kind="stable")
        quat = a[order, 3:] / qn[order, None]
        cov = cov_yaw = None
        if self.covs and len(self.covs) == len(self.rows):
            cov = np.asarray(self.covs, dtype=np.float64).reshape(-1, 2, 2)[ok][order]
            cov_yaw = np.asarray(self.covs_yaw, dtype=np.float64).reshape(-1, 3)[ok][order]
        return PoseSeries(
            t[order], a[order, :3], quat, int((~ok).sum()), frozenset(self.frames), cov, cov_yaw
        )


def pose_parts(msgtype: str, msg: Any) -> tuple[Any, Any]:
    """(position-like, quaternion-like) of an Odometry, PoseWithCovarianceStamped,
    PoseStamped or TransformStamped message (rosbags or rclpy flavour)."""
    if msgtype in (ODOMETRY, POSE_COV_STAMPED):
        return msg.pose.pose.position, msg.pose.pose.orientation
    if msgtype == POSE_STAMPED:
        return msg.pose.position, msg.pose.orientation
    if msgtype == TRANSFORM_STAMPED:
        return msg.transform.translation, msg.transform.rotation
    raise ValueError(f"not a pose-carrying message type: {msgtype}")


# --------------------------------------------------------------------------- geometry
def _wrap(a: FloatArray) -> FloatArray:
    return np.asarray(wrap_angle(np.asarray(a, dtype=np.float64)), dtype=np.float64)


def quat_multiply(q1: FloatArray, q2: FloatArray) -> FloatArray:
    """Hamilton products q1 * q2 of (N, 4) quaternions (x, y, z, w)."""
    x1, y1, z1, w1 = q1.T
    x2, y2, z2, w2 = q2.T
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        axis=1,
    )


def quat_rotate(q: FloatArray, v: FloatArray) -> FloatArray:
    """Rotate vectors v (N, 3) by unit quaternions q (N, 4)."""
    u, w = q[:, :3], q[:, 3:4]
    t = 2.0 * np.cross(u, v)  # t = 2 u x v
    return v + w * t + np.cross(u, t)  # v' = v + w t + u x t


def to_track(s: PoseSeries) -> Track2D:
    """The planar part (x, y, yaw) of a pose series."""
    return Track2D(s.t_ns, s.pos[:, :2].copy(), yaw_from_quats(s.quat))


def apply_se2(track: Track2D, x: float, y: float, yaw_rad: float) -> Track2D:
    """The track seen through the 2D rigid transform (x, y, yaw): p' = R p + t."""
    m = se2_matrix(x, y, yaw_rad)
    xy = track.xy @ m[:2, :2].T + m[:2, 2]
    return Track2D(track.t_ns, xy, _wrap(track.yaw + yaw_rad))


def compose_map_to_odom(tf: PoseSeries, vio: PoseSeries) -> PoseSeries:
    """ "VIO corrected by this transform": at each VIO stamp, the latest map->odom transform
    at or before it composed with the VIO pose (T_map_base = T_map_odom * T_odom_base, in
    3D). VIO samples before the first transform are left out."""
    idx = np.searchsorted(tf.t_ns, vio.t_ns, side="right") - 1
    ok = idx >= 0
    i = idx[ok]
    pos = quat_rotate(tf.quat[i], vio.pos[ok]) + tf.pos[i]
    quat = quat_multiply(tf.quat[i], vio.quat[ok])
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return PoseSeries(vio.t_ns[ok], pos, quat, 0, vio.frames)


# --------------------------------------------------------------------------- sampling
def sample_track(
    track: Track2D, t_query: IntArray, max_age_ns: int, interpolate: bool = True
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """The estimate (xy, yaw, available) of `track` at each stamp of `t_query`.

    Available where the latest sample at or before the stamp is at most `max_age_ns` old.
    With `interpolate`, a stamp strictly between two samples at most `max_age_ns` apart gets
    their linear interpolation (yaw along the shorter arc); otherwise the latest sample is
    held. Never extrapolates before the first sample."""
    m = int(t_query.size)
    xy = np.full((m, 2), np.nan)
    yaw = np.full(m, np.nan)
    n = track.size
    if n == 0 or m == 0:
        return xy, yaw, np.zeros(m, dtype=bool)
    i = np.searchsorted(track.t_ns, t_query, side="right") - 1
    ic = np.clip(i, 0, n - 1)
    age = t_query - track.t_ns[ic]
    ok = (i >= 0) & (age <= max_age_ns)
    xy[ok] = track.xy[ic[ok]]
    yaw[ok] = track.yaw[ic[ok]]
    if interpolate and n > 1:
        inx = np.minimum(ic + 1, n - 1)
        dt = track.t_ns[inx] - track.t_ns[ic]
        br = ok & (i + 1 < n) & (age > 0) & (dt > 0) & (dt <= max_age_ns)
        a, b = ic[br], inx[br]
        f = age[br].astype(np.float64) / dt[br].astype(np.float64)
        xy[br] = track.xy[a] + f[:, None] * (track.xy[b] - track.xy[a])
        yaw[br] = _wrap(track.yaw[a] + f * _wrap(track.yaw[b] - track.yaw[a]))
    return xy, yaw, ok


def coverage(t_ns: IntArray, t0: int, t1: int, max_age_ns: int) -> tuple[float, float]:
    """(covered seconds, longest uncovered gap in seconds) of [t0, t1] by the union of the
    intervals [t_i, t_i + max_age] of sorted stamps `t_ns`."""
    span = max(t1 - t0, 0)
    if t_ns.size == 0:
        return 0.0, span / _NS
    s = np.clip(t_ns, t0, t1)
    e = np.clip(t_ns + max_age_ns, t0, t1)
    # with sorted, equal-length intervals the union is sum_i [s_i, min(e_i, s_{i+1})]
    nxt = np.append(s[1:], np.int64(t1))
    ends = np.minimum(e, nxt)
    ends[-1] = e[-1]
    covered = float((ends - s).sum())
    gaps = np.concatenate([[s[0] - t0], nxt[:-1] - ends[:-1], [t1 - e[-1]]])
    return covered / _NS, float(gaps.max()) / _NS


def path_length(xy: FloatArray) -> FloatArray:
    """Cumulative 2D path length (m) along a polyline, starting at 0."""
    if xy.shape[0] == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])


# --------------------------------------------------------------------------- alignment
def anchor_first_pose(
    est: Track2D, truth: Track2D, max_age_ns: int, interpolate: bool = True
) -> tuple[Track2D | None, dict[str, Any] | None]:
    """The raw-VIO baseline: `est` mapped by the rigid 2D transform that takes its first
    pose with a truth pose available onto that truth pose (an oracle start)."""
    g_xy, g_yaw, ok = sample_track(truth, est.t_ns, max_age_ns, interpolate)
    if not ok.any():
        return None, None
    k = int(np.argmax(ok))
    m = se2_matrix(float(g_xy[k, 0]), float(g_xy[k, 1]), float(g_yaw[k])) @ np.linalg.inv(
        se2_matrix(float(est.xy[k, 0]), float(est.xy[k, 1]), float(est.yaw[k]))
    )
    x, y, th = se2_params(m)
    info = {
        "method": "first_pose",
        "t_s": (int(est.t_ns[k]) - int(truth.t_ns[0])) / _NS,
        "translation_m": [x, y],
        "rotation_deg": math.degrees(th),
    }
    return apply_se2(est, x, y, th), info


def align_start(
    est: Track2D,
    truth: Track2D,
    max_age_ns: int,
    interpolate: bool = True,
    distance_m: float = 10.0,
) -> tuple[Track2D | None, dict[str, Any] | None]:
    """Align a track in its own frame (e.g. `pdr_odom`) to the truth at its start.

    Translation: its first sample (with a truth pose available) goes onto the truth there.
    Rotation about that point: the least-squares 2D rotation between the estimate's and the
    truth's displacements from the start, over the truth stamps of the first `distance_m`
    of truth path, theta = atan2(sum a x b, sum a . b). If neither moved
    `_MIN_ALIGN_DISPLACEMENT_M` in that window, the heading difference at the start."""
    g_xy, g_yaw, ok = sample_track(truth, est.t_ns, max_age_ns, interpolate)
    if not ok.any():
        return None, None
    k = int(np.argmax(ok))
    t0 = int(est.t_ns[k])
    p0, g0 = est.xy[k], g_xy[k]
    e_xy, _, e_ok = sample_track(est, truth.t_ns, max_age_ns, interpolate)
    cum = path_length(truth.xy)
    cum0 = float(np.interp(float(t0), truth.t_ns.astype(np.float64), cum))
    sel = e_ok & (truth.t_ns >= t0) & (cum - cum0 <= distance_m)
    a = e_xy[sel] - p0
    b = truth.xy[sel] - g0
    moved = (
        a.shape[0] > 0
        and min(float(np.linalg.norm(a, axis=1).max()), float(np.linalg.norm(b, axis=1).max()))
        >= _MIN_ALIGN_DISPLACEMENT_M
    )
    if moved:
        cross = float((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum())
        dot = float((a * b).sum())
        th = math.atan2(cross, dot)
        method = "start_path"
        used = float(cum[sel].max() - cum0)
    else:
        th = float(_wrap(np.asarray([g_yaw[k] - est.yaw[k]]))[0])
        method = "start_heading"
        used = 0.0
    c, s = math.cos(th), math.sin(th)
    # p' = R (p - p0) + g0 = R p + (g0 - R p0)
    tx = float(g0[0] - (c * p0[0] - s * p0[1]))
    ty = float(g0[1] - (s * p0[0] + c * p0[1]))
    info = {
        "method": method,
        "t_s": (t0 - int(truth.t_ns[0])) / _NS,
        "translation_m": [tx, ty],
        "rotation_deg": math.degrees(th),
        "path_used_m": used,
    }
    return apply_se2(est, tx, ty, th), info


# --------------------------------------------------------------------------- scoring
@dataclass(frozen=True)
class Settings:
    """How estimates are sampled and aligned (recorded in metrics.json)."""

    max_age_ns: int
    interpolate: bool
    align_distance_m: float


@dataclass(frozen=True)
class Scored:
    """One scored source: its metrics entry plus the arrays the plots need."""

    key: str
    label: str
    kind: str
    metrics: dict[str, Any]
    track: Track2D | None  # in map
    err_m: FloatArray  # at each truth stamp, NaN where unavailable
    ckpt_err_m: FloatArray  # at each checkpoint, NaN where unavailable
    fix_t_ns: IntArray | None = None  # fix topics: stamps of the fixes scored at their own
    fix_err_m: FloatArray | None = None  # stamps, and their errors against the truth there


def error_stats(err: FloatArray) -> dict[str, float | None]:
    """RMSE, median, 95th percentile and max of non-negative errors (None if empty)."""
    if err.size == 0:
        return {"rmse": None, "median": None, "p95": None, "max": None}
    return {
        "rmse": float(np.sqrt(np.mean(err * err))),
        "median": float(np.median(err)),
        "p95": float(np.percentile(err, 95.0)),
        "max": float(err.max()),
    }


def _empty_entry(spec_label: str, topic: str, kind: str, frame: str) -> dict[str, Any]:
    """Every source entry has exactly these keys, in this order (None: not computable)."""
    return {
        "label": spec_label,
        "topic": topic,
        "kind": kind,
        "frame_id": frame,
        "aligned": None,
        "uses_truth": False,
        "samples": 0,
        "invalid_samples": 0,
        "scored_samples": 0,
        "availability": None,
        "longest_gap_s": None,
        "position_error_m": error_stats(np.zeros(0)),
        "heading_error_deg": {"rmse": None, "max": None},
        "checkpoints": {
            "total": 0,
            "count": 0,
            "missed": 0,
            "rmse_m": None,
            "p95_m": None,
            "max_m": None,
            "list": [],
        },
        "fix_count": None,
        "fix_rate_hz": None,
        "fix_error_m": None,
        "nees_position": None,
        "nees_pose": None,
        "error_memory": None,
        "updates": None,
        "alignment": None,
        "note": None,
    }


def score_track(
    entry: dict[str, Any],
    track: Track2D,
    truth: Track2D,
    ckpts: Checkpoints,
    st: Settings,
) -> tuple[FloatArray, FloatArray]:
    """Fill the error, availability and checkpoint fields of `entry` for a map-frame track;
    returns the per-truth-stamp and per-checkpoint errors (NaN where unavailable)."""
    t0, t1 = int(truth.t_ns[0]), int(truth.t_ns[-1])
    e_xy, e_yaw, ok = sample_track(track, truth.t_ns, st.max_age_ns, st.interpolate)
    err = np.full(truth.size, np.nan)
    err[ok] = np.linalg.norm(e_xy[ok] - truth.xy[ok], axis=1)
    dyaw = np.degrees(np.abs(_wrap(e_yaw[ok] - truth.yaw[ok])))
    entry["scored_samples"] = int(ok.sum())
    entry["position_error_m"] = error_stats(err[ok])
    entry["heading_error_deg"] = {
        "rmse": float(np.sqrt(np.mean(dyaw * dyaw))) if dyaw.size else None,
        "max": float(dyaw.max()) if dyaw.size else None,
    }
    covered_s, gap_s = coverage(track.t_ns, t0, t1, st.max_age_ns)
    entry["availability"] = covered_s / ((t1 - t0) / _NS) if t1 > t0 else None
    entry["longest_gap_s"] = gap_s if t1 > t0 else None

    c_xy, _, c_ok = sample_track(track, ckpts.t_ns, st.max_age_ns, st.interpolate)
    c_err = np.full(ckpts.t_ns.size, np.nan)
    c_err[c_ok] = np.linalg.norm(c_xy[c_ok] - ckpts.xy[c_ok], axis=1)
    good = c_err[c_ok]
    entry["checkpoints"] = {
        "total": int(ckpts.t_ns.size),
        "count": int(c_ok.sum()),
        "missed": int((~c_ok).sum()),
        "rmse_m": float(np.sqrt(np.mean(good * good))) if good.size else None,
        "p95_m": float(np.percentile(good, 95.0)) if good.size else None,
        "max_m": float(good.max()) if good.size else None,
        "list": [
            {
                "index": j,
                "t_s": (int(ckpts.t_ns[j]) - t0) / _NS,
                "x": float(ckpts.xy[j, 0]),
                "y": float(ckpts.xy[j, 1]),
                "error_m": float(c_err[j]) if c_ok[j] else None,
            }
            for j in range(ckpts.t_ns.size)
        ],
    }
    return err, c_err


def score_fixes(
    entry: dict[str, Any], track: Track2D, truth: Track2D, st: Settings
) -> tuple[IntArray, FloatArray]:
    """Fill the fix fields of `entry`: count, rate over the truth span, and the error of each
    fix against the truth at the fix's own stamp (returned as stamps and errors)."""
    t0, t1 = int(truth.t_ns[0]), int(truth.t_ns[-1])
    inside = (track.t_ns >= t0) & (track.t_ns <= t1)
    entry["fix_count"] = track.size
    entry["fix_rate_hz"] = float(inside.sum()) / ((t1 - t0) / _NS) if t1 > t0 else None
    g_xy, _, ok = sample_track(truth, track.t_ns, st.max_age_ns, st.interpolate)
    err = np.linalg.norm(track.xy[ok] - g_xy[ok], axis=1)
    entry["fix_error_m"] = error_stats(err)
    return track.t_ns[ok], err


def position_nees(
    track: Track2D, cov_xy: FloatArray, truth: Track2D, st: Settings
) -> tuple[dict[str, Any] | None, IntArray, FloatArray]:
    """The position NEES of a covariance-carrying track at each of its own stamps:
    e' P^-1 e with e the 2D error against the truth sampled at the stamp (the estimate rule)
    and P the x-y block of the message's own covariance (dimension 2: mean 2 when the
    covariance is right). Stamps without a truth sample are left out; stamps whose P is not
    finite and positive definite are counted in `skipped`. Returns the metrics entry (None
    without any sample) and the stamps and values."""
    g_xy, _, ok = sample_track(truth, track.t_ns, st.max_age_ns, st.interpolate)
    p = np.asarray(cov_xy, dtype=np.float64).reshape(-1, 2, 2)
    a, d = p[:, 0, 0], p[:, 1, 1]
    b = 0.5 * (p[:, 0, 1] + p[:, 1, 0])
    with np.errstate(invalid="ignore", over="ignore"):
        det = a * d - b * b
        good = np.isfinite(p).all(axis=(1, 2)) & (a > 0.0) & (d > 0.0) & (det > 0.0)
    use = ok & good
    e = track.xy[use] - g_xy[use]
    ex, ey = e[:, 0], e[:, 1]
    # [ex ey] [[a b] [b d]]^-1 [ex ey]' = (d ex^2 - 2 b ex ey + a ey^2) / det
    nees = (d[use] * ex * ex - 2.0 * b[use] * ex * ey + a[use] * ey * ey) / det[use]
    if not ok.any():
        return None, track.t_ns[use], nees
    entry: dict[str, Any] = {
        "dim": 2,
        "count": int(use.sum()),
        "skipped": int((ok & ~good).sum()),
        "mean": float(nees.mean()) if nees.size else None,
        "median": float(np.median(nees)) if nees.size else None,
        "in_95": float((nees <= CHI2_2_95).mean()) if nees.size else None,
        "bound_95": CHI2_2_95,
    }
    return entry, track.t_ns[use], nees


def pose_nees(
    track: Track2D, cov_xy: FloatArray, cov_yaw: FloatArray, truth: Track2D, st: Settings
) -> dict[str, Any] | None:
    """The (x, y, yaw) NEES of a covariance-carrying track at its own stamps, with the
    position-yaw cross terms as published: e' P^-1 e, e = (x, y, yaw) error against the
    truth sampled at the stamp (yaw wrapped), P the 3x3 (x, y, yaw) block (dimension 3:
    mean 3 when right). Stamps whose yaw variance is not finite or at least
    `YAW_UNKNOWN_RAD2` (a fix without a heading) are left out; stamps whose P is not
    finite and positive definite are counted in `skipped`. None without any sample."""
    g_xy, g_yaw, ok = sample_track(truth, track.t_ns, st.max_age_ns, st.interpolate)
    p = np.zeros((track.size, 3, 3))
    p[:, 0:2, 0:2] = np.asarray(cov_xy, dtype=np.float64).reshape(-1, 2, 2)
    cy = np.asarray(cov_yaw, dtype=np.float64).reshape(-1, 3)
    p[:, 0:2, 2] = p[:, 2, 0:2] = cy[:, 0:2]
    p[:, 2, 2] = cy[:, 2]
    p = 0.5 * (p + np.swapaxes(p, 1, 2))
    with np.errstate(invalid="ignore"):
        has_yaw = np.isfinite(cy[:, 2]) & (cy[:, 2] < YAW_UNKNOWN_RAD2)
    use = ok & has_yaw
    if not use.any():
        return None
    e = np.column_stack([track.xy[use] - g_xy[use], _wrap(track.yaw[use] - g_yaw[use])])
    pu = p[use]
    good: BoolArray = np.asarray(np.isfinite(pu).all(axis=(1, 2)), dtype=bool)
    good[good] = np.all(np.linalg.eigvalsh(pu[good]) > 0.0, axis=1)
    nees = np.einsum("ni,ni->n", e[good], np.linalg.solve(pu[good], e[good][:, :, None])[:, :, 0])
    return {
        "dim": 3,
        "count": int(good.sum()),
        "skipped": int((~good).sum()),
        "mean": float(nees.mean()) if nees.size else None,
        "median": float(np.median(nees)) if nees.size else None,
        "in_95": float((nees <= CHI2_3_95).mean()) if nees.size else None,
        "bound_95": CHI2_3_95,
    }


#: lags (s) at which `error_memory` reports the share of a fix source's error still shared
MEMORY_LAGS_S = (1.0, 10.0, 30.0)


def shared_share(t_ns: IntArray, w: FloatArray, lag_s: float) -> float | None:
    """The share of normalised error variance two fixes `lag_s` apart still have in common:
    sum_i w_i . w_j(i) / sum_i w_i . w_i over the fixes i that have a later one j(i), the
    first at least `lag_s` and at most 1.5 `lag_s` later (`w`: (N, k) errors, each divided
    by its own sigma). 1: one slowly varying error; 0: independent fixes. None without a
    pair."""
    lo = np.searchsorted(t_ns, t_ns + int(lag_s * _NS), side="left")
    ok = lo < t_ns.size
    j = np.minimum(lo, t_ns.size - 1)
    ok &= t_ns[j] - t_ns <= int(1.5 * lag_s * _NS)
    if not ok.any():
        return None
    w = w.reshape(t_ns.size, -1)
    den = float(np.einsum("ni,ni->", w[ok], w[ok]))
    return float(np.einsum("ni,ni->", w[ok], w[j[ok]])) / den if den > 0.0 else None


def error_memory(
    track: Track2D, cov_xy: FloatArray, cov_yaw: FloatArray | None, truth: Track2D,
    st: Settings,
) -> dict[str, Any] | None:
    """How long a fix source's errors last, and its heading's own score: the position errors
    whitened by each fix's x-y covariance (Cholesky) and the yaw errors divided by each fix's
    yaw sigma, their `shared_share` at each of `MEMORY_LAGS_S`, and the yaw error's RMS (deg)
    and mean normalised square (1 dof: 1 when the yaw variance is right) over the fixes
    that carry a heading. A filter that takes such fixes as independent is right only where
    the share is near 0; a share near 1 over tens of seconds is one slowly varying error (a
    bias state's job). None without a scored fix."""
    g_xy, g_yaw, ok = sample_track(truth, track.t_ns, st.max_age_ns, st.interpolate)
    p = np.asarray(cov_xy, dtype=np.float64).reshape(-1, 2, 2)
    p = 0.5 * (p + np.swapaxes(p, 1, 2))
    with np.errstate(invalid="ignore"):
        good = ok & np.isfinite(p).all(axis=(1, 2)) & (p[:, 0, 0] > 0.0)
    good[good] = np.linalg.eigvalsh(p[good]).min(axis=1) > 0.0
    if not good.any():
        return None
    t = track.t_ns[good]
    e = track.xy[good] - g_xy[good]
    w = np.linalg.solve(np.linalg.cholesky(p[good]), e[:, :, None])[:, :, 0]
    out: dict[str, Any] = {
        "lags_s": list(MEMORY_LAGS_S),
        "position_shared": [shared_share(t, w, lag) for lag in MEMORY_LAGS_S],
        "yaw_shared": None, "yaw_rmse_deg": None, "yaw_nees": None,
    }
    if cov_yaw is not None:
        vy = np.asarray(cov_yaw, dtype=np.float64).reshape(-1, 3)[:, 2]
        with np.errstate(invalid="ignore"):
            hy = ok & np.isfinite(vy) & (vy > 0.0) & (vy < YAW_UNKNOWN_RAD2)
        if hy.any():
            ey = _wrap(track.yaw[hy] - g_yaw[hy])
            z = ey / np.sqrt(vy[hy])
            out["yaw_shared"] = [shared_share(track.t_ns[hy], z, lag) for lag in MEMORY_LAGS_S]
            out["yaw_rmse_deg"] = float(np.degrees(np.sqrt(np.mean(ey * ey))))
            out["yaw_nees"] = float(np.mean(z * z))
    return out


def rotate_cov_xy(cov_xy: FloatArray, yaw_rad: float) -> FloatArray:
    """The x-y covariances seen through a rotation by `yaw_rad`: R P R'."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    r = np.array([[c, -s], [s, c]])
    return np.asarray(r @ cov_xy @ r.T, dtype=np.float64)


def fused_at_source_stamps(
    fused: Track2D, source_t_ns: IntArray, source_err_m: FloatArray, truth: Track2D,
    st: Settings,
) -> dict[str, Any]:
    """The fused output once it has each fix of a source, beside that fix: for every scored
    fix stamp, the fused track's first sample strictly after it (at most `st.max_age_ns`
    later) against the truth at that sample's own stamp, and the source's own error at its
    stamp. A fix exists only from its stamp on, so the output published before it (or an
    interpolation into it) is a prediction that could not have used it. `source_t_ns` /
    `source_err_m` are the source's scored stamps and errors (`score_fixes`); stamps with
    no fused sample after them are left out of both (`fused_missing`)."""
    if fused.size == 0:
        raise ValueError("fused_at_source_stamps: the fused track is empty")
    nxt = np.searchsorted(fused.t_ns, source_t_ns, side="right")
    j = np.minimum(nxt, fused.size - 1)
    f_ok = (nxt < fused.size) & (fused.t_ns[j] - source_t_ns <= st.max_age_ns)
    g_xy, _, g_ok = sample_track(truth, fused.t_ns[j], st.max_age_ns, st.interpolate)
    _, _, src_ok = sample_track(truth, source_t_ns, st.max_age_ns, st.interpolate)
    both = f_ok & g_ok
    fe = np.linalg.norm(fused.xy[j[both]] - g_xy[both], axis=1)
    se = np.asarray(source_err_m, dtype=np.float64)[both]

    def stats(e: FloatArray) -> dict[str, float | None]:
        full = error_stats(e)
        return {"rmse": full["rmse"], "max": full["max"]}

    f, s = stats(fe), stats(se)

    def ratio(a: float | None, b: float | None) -> float | None:
        return a / b if a is not None and b is not None and b > 0.0 else None

    return {
        "stamps": int(source_t_ns.size),
        "count": int(both.sum()),
        "fused_missing": int((src_ok & ~both).sum()),
        "fused": f,
        "source": s,
        "rmse_ratio": ratio(f["rmse"], s["rmse"]),
        "max_ratio": ratio(f["max"], s["max"]),
    }


# --------------------------------------------------------------------------- reading
def _check_type(bag: Path, topic: str, found: str, expected: str) -> None:
    if found and found != expected:
        raise BagError(f"{bag}: topic {topic} is {found}, expected {expected}")


def _read_truth(
    truth_bag: Path, say: Progress
) -> tuple[PoseSeries, Checkpoints, PoseSeries | None]:
    tops = bag_topics(truth_bag)
    if TRUTH_POSE_TOPIC not in tops:
        raise BagError(
            f"{truth_bag}: no {TRUTH_POSE_TOPIC} topic (the ground truth needed to score)"
        )
    _check_type(truth_bag, TRUTH_POSE_TOPIC, tops[TRUTH_POSE_TOPIC].msgtype, POSE_STAMPED)
    wanted = [TRUTH_POSE_TOPIC]
    if TRUTH_CHECKPOINT_TOPIC in tops:
        _check_type(
            truth_bag,
            TRUTH_CHECKPOINT_TOPIC,
            tops[TRUTH_CHECKPOINT_TOPIC].msgtype,
            POINT_STAMPED,
        )
        wanted.append(TRUTH_CHECKPOINT_TOPIC)
    if VIO_TOPIC in tops:
        _check_type(truth_bag, VIO_TOPIC, tops[VIO_TOPIC].msgtype, ODOMETRY)
        wanted.append(VIO_TOPIC)
    say(f"reading {', '.join(wanted)} from {truth_bag}")
    truth_rows, vio_rows = _PoseRows(), _PoseRows()
    c_t: list[int] = []
    c_xy: list[tuple[float, float]] = []
    for m in iter_messages(truth_bag, wanted):
        if m.topic == TRUTH_POSE_TOPIC:
            truth_rows.add(m.msgtype, m.msg)
        elif m.topic == VIO_TOPIC:
            vio_rows.add(m.msgtype, m.msg)
        else:
            c_t.append(stamp_to_ns(m.msg.header.stamp))
            c_xy.append((float(m.msg.point.x), float(m.msg.point.y)))
    truth = truth_rows.series()
    if truth.t_ns.size == 0:
        raise BagError(f"{truth_bag}: topic {TRUTH_POSE_TOPIC} has no valid samples")
    ct = np.asarray(c_t, dtype=np.int64)
    cxy = np.asarray(c_xy, dtype=np.float64).reshape(-1, 2)
    cok = np.isfinite(cxy).all(axis=1)
    order = np.argsort(ct[cok], kind="stable")
    ckpts = Checkpoints(ct[cok][order], cxy[cok][order], int((~cok).sum()))
    vio = vio_rows.series() if VIO_TOPIC in wanted else None
    return truth, ckpts, vio


def _read_outputs(
    out_bag: Path, say: Progress
) -> tuple[list[SourceSpec], dict[str, PoseSeries], tuple[IntArray, FloatArray, int] | None]:
    tops = bag_topics(out_bag)
    specs = [s for s in OUTPUT_SOURCES if s.topic in tops]
    for s in specs:
        _check_type(out_bag, s.topic, tops[s.topic].msgtype, s.msgtype)
    has_steps = PDR_STEPS_TOPIC in tops
    if has_steps:
        _check_type(out_bag, PDR_STEPS_TOPIC, tops[PDR_STEPS_TOPIC].msgtype, VECTOR3_STAMPED)
    wanted = [s.topic for s in specs] + ([PDR_STEPS_TOPIC] if has_steps else [])
    if not wanted:
        say(f"{out_bag}: none of the scored output topics is present")
        return [], {}, None
    say(f"reading {', '.join(wanted)} from {out_bag}")
    rows = {s.topic: _PoseRows() for s in specs}
    s_t: list[int] = []
    s_v: list[tuple[float, float]] = []
    for m in iter_messages(out_bag, wanted):
        if m.topic == PDR_STEPS_TOPIC:
            s_t.append(stamp_to_ns(m.msg.header.stamp))
            s_v.append((float(m.msg.vector.x), float(m.msg.vector.y)))
        else:
            rows[m.topic].add(m.msgtype, m.msg)
    steps = None
    if has_steps:
        v = np.asarray(s_v, dtype=np.float64).reshape(-1, 2)
        ok = np.isfinite(v).all(axis=1)
        steps = (np.asarray(s_t, dtype=np.int64)[ok], v[ok], int((~ok).sum()))
    return specs, {t: r.series() for t, r in rows.items()}, steps


def _find_walls(truth_bag: Path) -> Path | None:
    """`<truth>/../walls.csv`; for a bare .mcap file also the folder above its folder."""
    here = truth_bag.resolve()
    candidates = [here.parent / "walls.csv"]
    if here.is_file():
        candidates.append(here.parent.parent / "walls.csv")
    for c in candidates:
        if c.is_file():
            return c
    return None


# --------------------------------------------------------------------------- evaluate
def evaluate(
    out_bag: Path | None,
    truth_bag: Path,
    out_dir: Path | None = None,
    walls: np.ndarray | None = None,
    progress: Progress | None = None,
    *,
    max_age_s: float = 1.0,
    interpolate: bool = True,
    align_distance_m: float = 10.0,
) -> dict[str, Any]:
    """Score the outputs in `out_bag` (None: baseline only) against the ground truth of
    `truth_bag`; write metrics.json and plots into `out_dir` if given; return the metrics.

    `walls` is an (N, 4) array of wall segments for the trajectory plot; if None,
    `<truth_bag>/../walls.csv` is used when present. `progress` receives one-line status
    messages. Raises BagError (one line, naming the recording and topic) when the truth
    recording lacks `/ground_truth/pose` or a topic has the wrong type."""
    if not (math.isfinite(max_age_s) and max_age_s > 0.0):
        raise ValueError(f"max_age_s must be a positive number, got {max_age_s}")
    if not (math.isfinite(align_distance_m) and align_distance_m > 0.0):
        raise ValueError(f"align_distance_m must be a positive number, got {align_distance_m}")
    say: Progress = progress if progress is not None else (lambda _msg: None)
    truth_bag = Path(truth_bag)
    st = Settings(int(round(max_age_s * _NS)), bool(interpolate), float(align_distance_m))
    warnings: list[str] = []

    truth_s, ckpts, vio_s = _read_truth(truth_bag, say)
    truth = to_track(truth_s)
    t0, t1 = int(truth.t_ns[0]), int(truth.t_ns[-1])
    if truth_s.invalid:
        warnings.append(f"{TRUTH_POSE_TOPIC}: {truth_s.invalid} invalid samples skipped")
    if ckpts.invalid:
        warnings.append(f"{TRUTH_CHECKPOINT_TOPIC}: {ckpts.invalid} invalid points skipped")
    if truth_s.frames - {"map"}:
        warnings.append(f"{TRUTH_POSE_TOPIC}: frame_id {sorted(truth_s.frames)}, expected map")

    specs: list[SourceSpec] = []
    series: dict[str, PoseSeries] = {}
    steps = None
    if out_bag is not None:
        specs, series, steps = _read_outputs(Path(out_bag), say)

    scored: list[Scored] = []
    # ---- baseline: raw VIO anchored at its first pose
    say(f"scoring {BASELINE_LABEL}")
    entry = _empty_entry(BASELINE_LABEL, VIO_TOPIC, "baseline", "odom")
    entry["aligned"] = "first_pose"
    entry["uses_truth"] = True
    base_track: Track2D | None = None
    err = np.full(truth.size, np.nan)
    c_err = np.full(ckpts.t_ns.size, np.nan)
    if vio_s is None:
        entry["note"] = f"no {VIO_TOPIC} in the truth recording"
    else:
        entry["samples"] = int(vio_s.t_ns.size) + vio_s.invalid
        entry["invalid_samples"] = vio_s.invalid
        base_track, entry["alignment"] = anchor_first_pose(
            to_track(vio_s), truth, st.max_age_ns, st.interpolate
        )
        if base_track is None:
            entry["note"] = f"{VIO_TOPIC} does not overlap the ground truth in time"
        else:
            err, c_err = score_track(entry, base_track, truth, ckpts, st)
            entry["note"] = "oracle start: anchored to the truth pose at its first sample"
    scored.append(Scored(BASELINE_KEY, BASELINE_LABEL, "baseline", entry, base_track, err, c_err))

    # ---- outputs of contract section 3
    for spec in specs:
        say(f"scoring {spec.topic}")
        s = series[spec.topic]
        entry = _empty_entry(spec.label, spec.topic, spec.kind, spec.frame_id)
        entry["samples"] = int(s.t_ns.size) + s.invalid
        entry["invalid_samples"] = s.invalid
        if s.invalid:
            warnings.append(f"{spec.topic}: {s.invalid} invalid (non-finite) samples skipped")
        if s.frames - {spec.frame_id}:
            warnings.append(f"{spec.topic}: frame_id {sorted(s.frames)}, expected {spec.frame_id}")
        track: Track2D | None = None
        fix_t: IntArray | None = None
        fix_e: FloatArray | None = None
        if spec.kind == "transform":
            entry["updates"] = int(s.t_ns.size)
            if vio_s is None:
                entry["note"] = f"no {VIO_TOPIC} in the truth recording to compose with"
            else:
                track = to_track(compose_map_to_odom(s, vio_s))
                entry["note"] = f"latest transform at or before each {VIO_TOPIC} stamp"
        elif spec.topic == PDR_ODOM_TOPIC:
            entry["aligned"] = "start"
            entry["uses_truth"] = True
            track, entry["alignment"] = align_start(
                to_track(s), truth, st.max_age_ns, st.interpolate, st.align_distance_m
            )
            if track is None and s.t_ns.size:
                entry["note"] = f"{spec.topic} does not overlap the ground truth in time"
            elif track is not None and s.cov_xy is not None:
                # the covariance is in pdr_odom: turned by the same alignment rotation
                rot = math.radians(entry["alignment"]["rotation_deg"])
                entry["nees_position"] = position_nees(
                    track, rotate_cov_xy(s.cov_xy, rot), truth, st
                )[0]
        else:
            track = to_track(s)
            if spec.kind == "fix":
                fix_t, fix_e = score_fixes(entry, track, truth, st)
            if s.cov_xy is not None:
                entry["nees_position"] = position_nees(track, s.cov_xy, truth, st)[0]
                if spec.kind == "fix" and s.cov_yaw is not None:
                    entry["nees_pose"] = pose_nees(track, s.cov_xy, s.cov_yaw, truth, st)
                if spec.kind == "fix":
                    entry["error_memory"] = error_memory(track, s.cov_xy, s.cov_yaw, truth, st)
        err = np.full(truth.size, np.nan)
        c_err = np.full(ckpts.t_ns.size, np.nan)
        if track is not None:
            err, c_err = score_track(entry, track, truth, ckpts, st)
        if (track is None or track.size == 0) and entry["note"] is None:
            entry["note"] = "no valid samples"
        scored.append(
            Scored(spec.topic, spec.label, spec.kind, entry, track, err, c_err, fix_t, fix_e)
        )

    # ---- step count
    pdr_steps = None
    if steps is not None:
        s_t, s_v, s_bad = steps
        inside = (s_t >= t0) & (s_t <= t1)
        pdr_steps = {
            "count": int(s_t.size),
            "invalid": s_bad,
            "rate_hz": float(inside.sum()) / ((t1 - t0) / _NS) if t1 > t0 else None,
            "distance_m": float(np.linalg.norm(s_v, axis=1).sum()),
        }

    # ---- the fused output at each fix source's own stamps
    at_stamps: dict[str, Any] | None = None
    fused = next((sc for sc in scored if sc.key == FUSED_TOPIC), None)
    if fused is not None and fused.track is not None and fused.track.size:
        at_stamps = {"fused": FUSED_TOPIC, "sources": {}}
        for sc in scored:
            if sc.kind == "fix" and sc.fix_t_ns is not None and sc.fix_err_m is not None:
                at_stamps["sources"][sc.key] = fused_at_source_stamps(
                    fused.track, sc.fix_t_ns, sc.fix_err_m, truth, st
                )

    walls_arr, walls_src = _resolve_walls(walls, truth_bag, warnings)
    metrics: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "truth_bag": str(truth_bag),
        "out_bag": str(out_bag) if out_bag is not None else None,
        "settings": {
            "max_age_s": st.max_age_ns / _NS,
            "estimate_rule": "linear" if st.interpolate else "hold",
            "align_distance_m": st.align_distance_m,
        },
        "truth": {
            "samples": int(truth.size),
            "invalid_samples": truth_s.invalid,
            "start_ns": t0,
            "duration_s": (t1 - t0) / _NS,
            "path_length_m": float(path_length(truth.xy)[-1]),
            "checkpoints": int(ckpts.t_ns.size),
        },
        "sources": {sc.key: sc.metrics for sc in scored},
        "fused_at_source_stamps": at_stamps,
        "pdr_steps": pdr_steps,
        "walls": walls_src,
        "warnings": warnings,
        "files": [],
    }
    metrics = _rounded(metrics)
    if out_dir is not None:
        _write_outputs(Path(out_dir), metrics, scored, truth, ckpts, walls_arr, say)
    return metrics


def _resolve_walls(
    walls: np.ndarray | None, truth_bag: Path, warnings: list[str]
) -> tuple[FloatArray | None, str | None]:
    if walls is not None:
        arr = np.asarray(walls, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 4:
            raise ValueError(f"walls must be an (N, 4) array, got shape {arr.shape}")
        return arr, "given"
    path = _find_walls(truth_bag)
    if path is None:
        return None, None
    try:
        return load_walls(path), str(path)
    except MapSourceError as exc:  # a plot decoration: say so, score anyway
        warnings.append(f"walls not drawn: {exc}")
        return None, None


# --------------------------------------------------------------------------- rounding
#: digits kept in metrics.json by the unit suffix of a key; nested values inherit them
_SUFFIX_DIGITS = (("_deg", 3), ("_hz", 3), ("_s", 3), ("_m", 4), ("availability", 4))


def _digits(key: str, inherited: int) -> int:
    for suffix, nd in _SUFFIX_DIGITS:
        if key.endswith(suffix):
            return nd
    return inherited


def _rounded(obj: Any, nd: int = 4) -> Any:
    """Plain-JSON copy of `obj`: floats rounded (0.1 mm, 1 ms, 0.001 deg), non-finite
    floats as None, numpy scalars as Python ones."""
    if isinstance(obj, dict):
        return {k: _rounded(v, _digits(k, nd)) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_rounded(v, nd) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return round(f, nd) if math.isfinite(f) else None
    return obj


# --------------------------------------------------------------------------- writing
def _write_outputs(
    out_dir: Path,
    metrics: dict[str, Any],
    scored: Sequence[Scored],
    truth: Track2D,
    ckpts: Checkpoints,
    walls: FloatArray | None,
    say: Progress,
) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise IndoorlocError(f"{out_dir}: cannot create output folder: {exc.strerror}") from None
    say(f"writing plots and metrics.json to {out_dir}")
    files = {
        "trajectories.png": _plot_trajectories(scored, truth, ckpts, walls),
        "error_cdf.png": _plot_cdf(scored),
        "error_vs_time.png": _plot_error_time(scored, truth, ckpts),
    }
    metrics["files"] = [*files, "metrics.json"]
    try:
        for name, data in files.items():
            atomic_write_bytes(out_dir / name, data)
        text = json.dumps(metrics, indent=2, allow_nan=False) + "\n"
        atomic_write_bytes(out_dir / "metrics.json", text.encode("utf-8"))
    except OSError as exc:
        raise IndoorlocError(f"{out_dir}: cannot write: {exc.strerror or exc}") from None


# --------------------------------------------------------------------------- plots
def _new_figure(w_in: float, h_in: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _color(key: str) -> str:
    return _COLORS.get(key, "tab:gray")


def _plot_trajectories(
    scored: Sequence[Scored], truth: Track2D, ckpts: Checkpoints, walls: FloatArray | None
) -> bytes:
    from matplotlib.collections import LineCollection

    fig = _new_figure(10.0, 7.5)
    ax = fig.add_subplot()
    base = [truth.xy]
    if walls is not None and walls.size:
        ax.add_collection(
            LineCollection(list(walls.reshape(-1, 2, 2)), colors="0.6", linewidths=1.5, zorder=1)
        )
        ax.plot([], [], color="0.6", lw=1.5, label="walls")
        base.append(walls.reshape(-1, 2))
    ax.plot(truth.xy[:, 0], truth.xy[:, 1], color="black", lw=1.6, label="truth", zorder=3)
    ax.plot(*truth.xy[0], "o", color="black", ms=6, zorder=4)
    everything = list(base)
    for sc in scored:
        tr = sc.track
        if tr is None or tr.size == 0:
            continue
        rmse = sc.metrics["position_error_m"]["rmse"]
        lab = f"{sc.label} (RMSE {rmse:.2f} m)" if rmse is not None else sc.label
        if sc.kind == "fix":
            ax.plot(tr.xy[:, 0], tr.xy[:, 1], ".", ms=4, color=_color(sc.key), label=lab, zorder=5)
        else:
            ax.plot(tr.xy[:, 0], tr.xy[:, 1], lw=1.0, color=_color(sc.key), label=lab, zorder=4)
        everything.append(tr.xy)
    if ckpts.t_ns.size:
        ax.plot(
            ckpts.xy[:, 0],
            ckpts.xy[:, 1],
            "*",
            color="gold",
            mec="black",
            ms=12,
            label="checkpoints",
            zorder=6,
        )
        for j, (x, y) in enumerate(ckpts.xy):
            ax.annotate(str(j), (x, y), textcoords="offset points", xytext=(6, 6), fontsize=8)
    # frame the floor plan and truth; let estimates widen it, but at most by its own size
    b = np.concatenate(base)
    lo, hi = b.min(axis=0), b.max(axis=0)
    size = np.maximum(hi - lo, 1.0)
    a = np.concatenate(everything)
    a = a[np.isfinite(a).all(axis=1)]
    lo2 = np.maximum(a.min(axis=0), lo - size)
    hi2 = np.minimum(a.max(axis=0), hi + size)
    pad = 0.05 * (hi2 - lo2) + 0.5
    ax.set_xlim(lo2[0] - pad[0], hi2[0] + pad[0])
    ax.set_ylim(lo2[1] - pad[1], hi2[1] + pad[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_title("Trajectories in map")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _png(fig)


def _plot_cdf(scored: Sequence[Scored]) -> bytes:
    fig = _new_figure(8.0, 5.0)
    ax = fig.add_subplot()
    drawn = False
    for sc in scored:
        e = np.sort(sc.err_m[np.isfinite(sc.err_m)])
        if e.size == 0:
            continue
        frac = np.arange(1, e.size + 1) / e.size
        av = sc.metrics["availability"]
        lab = sc.label + (f" (avail {100 * av:.0f}%)" if av is not None else "")
        ax.step(e, frac, where="post", color=_color(sc.key), label=lab)
        drawn = True
    ax.set_xlabel("2D position error [m]")
    ax.set_ylabel("fraction of scored truth stamps")
    ax.set_ylim(0.0, 1.02)
    ax.set_xlim(left=0.0)
    ax.set_title("Position error CDF")
    ax.grid(True, alpha=0.3)
    if drawn:
        ax.legend(loc="lower right", fontsize=8)
    return _png(fig)


def _plot_error_time(scored: Sequence[Scored], truth: Track2D, ckpts: Checkpoints) -> bytes:
    n = len(scored)
    fig = _new_figure(10.0, 1.2 + 1.8 * n)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    t = (truth.t_ns - truth.t_ns[0]) / _NS
    tc = (ckpts.t_ns - truth.t_ns[0]) / _NS
    for ax, sc in zip(axes, scored):
        if sc.fix_t_ns is not None and sc.fix_err_m is not None:
            ax.plot(
                t,
                sc.err_m,
                lw=0.8,
                color=_color(sc.key),
                alpha=0.35,
                label="held/interpolated at truth stamps",
            )
            ax.plot(
                (sc.fix_t_ns - truth.t_ns[0]) / _NS,
                sc.fix_err_m,
                "o",
                ms=3,
                color=_color(sc.key),
                label="at the fix's own stamp",
            )
            ax.legend(loc="upper right", fontsize=7)
        else:
            ax.plot(t, sc.err_m, lw=1.0, color=_color(sc.key))
        for x in tc:
            ax.axvline(x, color="0.7", lw=0.8, ls=":")
        ok = np.isfinite(sc.ckpt_err_m)
        if ok.any():
            ax.plot(tc[ok], sc.ckpt_err_m[ok], "*", color="gold", mec="black", ms=8)
        rmse = sc.metrics["position_error_m"]["rmse"]
        title = sc.label + (f"  RMSE {rmse:.2f} m" if rmse is not None else "  (not scored)")
        ax.set_title(title, fontsize=9, loc="left")
        ax.set_ylabel("error [m]")
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time since truth start [s]  (stars: checkpoint errors)")
    return _png(fig)


# --------------------------------------------------------------------------- table
def _fmt(v: float | None, spec: str, width: int) -> str:
    return f"{'-' if v is None else format(v, spec):>{width}}"


def format_table(metrics: dict[str, Any]) -> str:
    """A fixed-width table for the terminal: one row per scored source, then the step
    count and any warnings."""
    head = (
        f"{'source':<34} {'avail':>6} {'rmse_m':>7} {'med_m':>7} {'p95_m':>7} {'max_m':>7} "
        f"{'hdg_deg':>7} {'ckpt':>5} {'ckpt_m':>7}  notes"
    )
    lines = [head, "-" * len(head)]
    for src in metrics.get("sources", {}).values():
        pe = src["position_error_m"]
        ck = src["checkpoints"]
        av = src["availability"]
        notes = []
        if src["fix_count"] is not None:
            rate = src["fix_rate_hz"]
            own = (src["fix_error_m"] or {}).get("rmse")
            notes.append(
                f"{src['fix_count']} fixes"
                + (f" {rate:.2f} Hz" if rate else "")
                + (f", own-stamp rmse {own:.3f} m" if own is not None else "")
            )
        nees = src.get("nees_position")
        if nees is not None and nees["mean"] is not None:
            notes.append(f"NEES {nees['mean']:.2f} ({100.0 * nees['in_95']:.0f}% in 95% bound)")
        if src["updates"] is not None:
            notes.append(f"{src['updates']} updates")
        if src["aligned"] is not None:
            notes.append(f"aligned {src['aligned']}")
        if src["invalid_samples"]:
            notes.append(f"{src['invalid_samples']} invalid")
        if src["scored_samples"] == 0 and src["note"]:
            notes.append(src["note"])
        ckpt = f"{ck['count']}/{ck['total']}" if ck["total"] else "-"
        lines.append(
            f"{src['label'][:34]:<34} "
            + _fmt(None if av is None else 100.0 * av, ".1f", 5)
            + "%"
            + " "
            + _fmt(pe["rmse"], ".3f", 7)
            + " "
            + _fmt(pe["median"], ".3f", 7)
            + " "
            + _fmt(pe["p95"], ".3f", 7)
            + " "
            + _fmt(pe["max"], ".3f", 7)
            + " "
            + _fmt(src["heading_error_deg"]["rmse"], ".2f", 7)
            + f" {ckpt:>5} "
            + _fmt(ck["rmse_m"], ".3f", 7)
            + ("  " + ", ".join(notes) if notes else "")
        )
    at = metrics.get("fused_at_source_stamps") or {}
    for topic, c in (at.get("sources") or {}).items():
        if not c["count"]:
            continue
        lines.append(
            f"{at['fused']} at the {c['count']} {topic} stamps: rmse {c['fused']['rmse']:.3f} "
            f"vs {c['source']['rmse']:.3f} m, max {c['fused']['max']:.3f} vs "
            f"{c['source']['max']:.3f} m (fused / source)"
        )
    steps = metrics.get("pdr_steps")
    truth = metrics.get("truth", {})
    if steps is not None:
        lines.append(
            f"/pdr/steps: {steps['count']} steps, {steps['distance_m']:.1f} m "
            f"(truth path {truth.get('path_length_m', float('nan')):.1f} m)"
        )
    for w in metrics.get("warnings", []):
        lines.append(f"warning: {w}")
    return "\n".join(lines)
