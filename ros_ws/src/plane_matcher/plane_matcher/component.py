"""plane_matcher component (ROS-free): plane-level matching of the detected vertical planes
(`/vio/planes`, in the drifting `odom` frame) against the wall model (`/map/planes`) to
remove VIO drift.

Flow: `/map/planes` builds the `WallModel` (indexes and pair table); `/vio/odom` keeps the
device pose and the distance walked; `/vio/planes` updates the live `PlaneSet`. A match runs
on a planes update, at most once per `match_interval_s` (an update that arrives sooner is
matched on a later message), at the latest VIO pose: the working set of planes near the
device goes to the `Tracker` (local search under the propagated prior, or global search
and confirmation when lost). An accepted transform is published as the correction
`/plane_matcher/map_to_odom` (map -> odom, yaw only, rigid at the device) and, when its
position sigma is at most `max_fix_sigma_m`, as the device pose `/plane_matcher/fix`, both
at the stamp of the VIO pose used. Nothing non-finite is ever published.

Outside priors (`priors.py`): the latest `/pdr/odom` (a rough device heading, pdr_odom's
x axis at `pdr_yaw_offset_deg` in the map) and `/marker_locator/fix` (a device pose in the
map), neither of which depends on the plane fixes, are carried through the VIO pose at
their stamps into statements about `map <- odom` and handed to the tracker, which uses
them only to choose among its own candidates while relocalizing."""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from indoorloc_core import msgs
from indoorloc_core.component import Component, Output, ParamSpec
from indoorloc_core.geometry import quat_from_yaw, wrap_angle, yaw_from_quat

from .drift_rate import DriftRateEstimator
from .errors import PlaneMatcherError
from .matcher import MatchConfig
from .model import ModelConfig, WallModel
from .plane_set import PlaneSet, WorkingSetConfig, working_set
from .priors import HeadingTerm, OutsidePrior, PointTerm, Term
from .segments import FloatArray
from .tracker import LOST, Decision, Tracker, TrackerConfig

FIX_TOPIC = "/plane_matcher/fix"
MAP_TO_ODOM_TOPIC = "/plane_matcher/map_to_odom"
PDR_TOPIC = "/pdr/odom"
MARKER_FIX_TOPIC = "/marker_locator/fix"
#: a prior's variance at or above this (rad^2 for yaw) says "unknown": the term is left out
PRIOR_UNKNOWN_VAR = 1e3

#: variance published for the components a plane match does not estimate (z, roll, pitch)
UNKNOWN_VAR = 1e6
#: floors of the published variances: position (m^2) and yaw (rad^2)
MIN_POS_VAR = 1e-4
MIN_YAW_VAR = math.radians(0.1) ** 2
#: a VIO step longer than this (m) is a reset or a jump, not walking: not added to the path
MAX_VIO_STEP_M = 5.0
#: planes stamped this far ahead of the VIO come from another clock: the age check is moot
CLOCK_MISMATCH_NS = 10_000_000_000


# --------------------------------------------------------------------------- adapters
@dataclass(frozen=True)
class Pose2D:
    """The planar part of a VIO pose, plus what the outputs need of the rest."""

    stamp_ns: int
    x: float
    y: float
    z: float
    yaw_rad: float
    quat: tuple[float, float, float, float]  # full orientation (x, y, z, w), unit


def odom_to_pose2d(msg: Any) -> Pose2D | None:
    """nav_msgs/Odometry (either flavour) to a Pose2D; None when a field is non-finite or
    the quaternion is zero."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    vals = [float(v) for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w)]
    if not all(math.isfinite(v) for v in vals):
        return None
    n = math.sqrt(sum(v * v for v in vals[3:]))
    if n < 1e-9:
        return None
    quat = (vals[3] / n, vals[4] / n, vals[5] / n, vals[6] / n)
    return Pose2D(msgs.stamp_to_ns(msg.header.stamp), vals[0], vals[1], vals[2],
                  yaw_from_quat(*quat), quat)


@dataclass(frozen=True)
class OutsidePose:
    """An outside statement about the device in the map at `stamp_ns`: a heading
    (`yaw_rad`, variance `yaw_var`; None when it gives none) and/or a position (`xy`,
    covariance `xy_cov`; None when it gives none)."""

    stamp_ns: int
    yaw_rad: float | None
    yaw_var: float
    xy: tuple[float, float] | None = None
    xy_cov: FloatArray | None = None


def _cov6(msg_cov: Any) -> FloatArray | None:
    """A 6x6 pose covariance (x, y, z, roll, pitch, yaw) from its 36 numbers, or None."""
    c = np.asarray(list(msg_cov), dtype=np.float64)
    return c.reshape(6, 6) if c.size == 36 else None


def _msg_yaw(q: Any) -> float | None:
    vals = [float(v) for v in (q.x, q.y, q.z, q.w)]
    if not all(math.isfinite(v) for v in vals) or math.sqrt(sum(v * v for v in vals)) < 1e-9:
        return None
    return yaw_from_quat(*vals)


def pdr_heading_from_odom(msg: Any, offset_rad: float) -> OutsidePose | None:
    """The device heading in the map from a `/pdr/odom` Odometry (either flavour): the
    yaw of base_link in pdr_odom (x magnetic east) plus `offset_rad` (the map yaw of
    pdr_odom's x axis), with the message's yaw variance (NaN when it has none usable).
    None when the orientation is non-finite or zero."""
    yaw = _msg_yaw(msg.pose.pose.orientation)
    if yaw is None:
        return None
    cov = _cov6(msg.pose.covariance)
    var = float(cov[5, 5]) if cov is not None else math.nan
    if not (math.isfinite(var) and var > 0.0):
        var = math.nan
    return OutsidePose(msgs.stamp_to_ns(msg.header.stamp),
                       float(wrap_angle(yaw + offset_rad)), var)


def outside_pose_from_fix(msg: Any) -> OutsidePose | None:
    """A device pose in the map from a PoseWithCovarianceStamped (either flavour): the
    position with its 2x2 covariance and the yaw with its variance (left out when the
    covariance calls it unknown, >= PRIOR_UNKNOWN_VAR). None when the position or its
    covariance is non-finite or not positive definite."""
    p = msg.pose.pose.position
    xy = (float(p.x), float(p.y))
    cov = _cov6(msg.pose.covariance)
    if cov is None or not all(math.isfinite(v) for v in xy):
        return None
    c2 = cov[0:2, 0:2]
    c2 = 0.5 * (c2 + c2.T)
    if not np.isfinite(c2).all() or float(np.linalg.eigvalsh(c2).min()) <= 0.0:
        return None
    yaw = _msg_yaw(msg.pose.pose.orientation)
    var = float(cov[5, 5])
    if yaw is None or not (math.isfinite(var) and 0.0 < var < PRIOR_UNKNOWN_VAR):
        yaw, var = None, math.nan
    return OutsidePose(msgs.stamp_to_ns(msg.header.stamp), yaw, var, xy, c2)


def segments_from_markers(msg: Any) -> tuple[FloatArray, int]:
    """The map's wall segments from a MarkerArray of LINE_LIST markers (either flavour):
    consecutive point pairs are segments, z is ignored. Returns ((N, 4) array, number of
    point pairs or markers dropped: other types or actions, an odd point, a non-finite
    coordinate)."""
    rows: list[tuple[float, float, float, float]] = []
    dropped = 0
    for mk in getattr(msg, "markers", None) or ():
        if int(mk.action) == msgs.ACTION_DELETEALL:
            rows.clear()  # the message replaces the whole map anyway
            continue
        if int(mk.action) != msgs.ACTION_ADD or int(mk.type) != msgs.LINE_LIST:
            dropped += 1
            continue
        pts = list(mk.points)
        if len(pts) % 2:
            dropped += 1
            pts = pts[:-1]
        for a, b in zip(pts[0::2], pts[1::2]):
            row = (float(a.x), float(a.y), float(b.x), float(b.y))
            if all(math.isfinite(v) for v in row):
                rows.append(row)
            else:
                dropped += 1
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4), dropped


def markers_stamp_ns(msg: Any, fallback_ns: int) -> int:
    """The measurement time of a MarkerArray: the latest stamp in its markers' headers (a
    MarkerArray has no header of its own, so live the shell can only give the arrival
    time), or `fallback_ns` when no marker carries one."""
    best = 0
    for mk in getattr(msg, "markers", None) or ():
        h = getattr(mk, "header", None)
        if h is not None:
            try:
                best = max(best, msgs.stamp_to_ns(h.stamp))
            except (AttributeError, TypeError, ValueError):
                continue
    return best if best > 0 else int(fallback_ns)


def _quat_mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Hamilton product a * b of quaternions (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


# --------------------------------------------------------------------------- parameters
def _p(name: str, default: Any, description: str, lo: float | None = None,
       hi: float | None = None, choices: tuple[str, ...] = ()) -> ParamSpec:
    # every parameter is read when the node starts: read-only, so that `ros2 param set`
    # never seems to succeed while changing nothing
    return ParamSpec(name, default, description, lo, hi, read_only=True, choices=choices)


PARAMS: tuple[ParamSpec, ...] = (
    # node
    _p("map_frame", "map", "frame of the map, the fix and the correction's parent"),
    _p("odom_frame", "odom", "frame of /vio/planes and the correction's child; plane markers "
       "in another frame are dropped"),
    _p("match_interval_s", 0.4, "minimum time between two matches (s); a planes update that "
       "comes sooner is matched later; 0 = every update", 0.0, 60.0),
    _p("max_vio_age_s", 0.5, "a match needs a VIO pose at most this old (s) at the planes "
       "update", 0.01, 10.0),
    _p("seed", 0, "seed of the random draws of detected pairs (results are reproducible)",
       0, 2**31 - 1),
    # transform
    _p("transform_model", "rigid", "rigid (x, y, yaw) or similarity (x, y, yaw, scale)",
       choices=("rigid", "similarity")),
    _p("scale_prior_sigma", 0.05, "similarity only: sigma of the prior on ln(scale) around "
       "1 (VIO is metric)", 1e-4, 1.0),
    # working set
    _p("working_radius_m", 20.0, "planes within this distance of the device are matched (m)",
       1.0, 200.0),
    _p("max_planes", 40, "at most this many planes per match (the most informative)", 2, 1000),
    _p("min_plane_length_m", 0.3, "shorter detected planes are ignored (m)", 0.0, 10.0),
    _p("max_plane_path_m", 50.0, "planes whose line was registered more than this distance "
       "walked ago are ignored (m)", 1.0, 10000.0),
    _p("plane_noise_m", 0.05, "noise of a freshly detected plane's endpoints across its line "
       "(m)", 0.001, 1.0),
    _p("plane_drift_per_m", 0.02, "noise added per metre walked since a plane's line was "
       "registered (VIO drift, m/m)", 0.0, 1.0),
    _p("reobserved_age_m", 5.0, "a plane the detector re-observed (extended: its view agreed "
       "with the line) counts as no older than this plus the metres walked since, for its "
       "noise and for max_plane_path_m (m); a large value turns this off", 0.0, 1e9),
    _p("drift_pair_m", 10.0, "published covariance: the VIO drift rate is measured from the "
       "change of accepted transforms this far apart in metres walked (up to twice it); 0 = "
       "keep plane_drift_per_m (m)", 0.0, 1000.0),
    _p("drift_average_m", 30.0, "published covariance: the measured drift rate is averaged "
       "over about this distance walked (m)", 0.1, 10000.0),
    _p("stale_drift_cov", True, "published covariance: along a direction no fresh plane has "
       "constrained for D metres walked (along a corridor), the position sigma is at least "
       "sqrt(2) x the measured per-axis drift rate x D (VIO drift is correlated: linear)"),
    _p("line_change_deg", 0.5, "a plane update that turns its line by more than this (deg) "
       "re-registers it", 0.0, 45.0),
    _p("line_change_m", 0.02, "... or moves it sideways by more than this (m)", 0.0, 5.0),
    # pairs and hypotheses
    _p("min_pair_angle_deg", 45.0, "two detected planes form a pair if their lines differ by "
       "at least this (deg)", 20.0, 90.0),
    _p("pair_max_spacing_m", 6.0, "... and are at most this far apart (m)", 0.5, 50.0),
    _p("pair_angle_tol_deg", 5.0, "tolerance on matching a detected pair's angle difference "
       "with a model pair's (deg)", 0.1, 15.0),
    _p("pair_spacing_tol_m", 0.5, "tolerance on matching a pair's spacing (m)", 0.0, 10.0),
    _p("max_det_pairs", 12, "detected pairs drawn per match", 1, 500),
    _p("max_hypotheses", 400, "hypothesis clusters scored per match", 1, 100000),
    # scoring
    _p("inlier_angle_tol_deg", 5.0, "a detection is an inlier of a model segment within this "
       "angle (deg)", 0.1, 30.0),
    _p("inlier_dist_tol_m", 0.3, "... and this distance of its endpoints to the line (m)",
       0.01, 5.0),
    _p("min_overlap", 0.5, "... and this fraction of its length inside the segment's extent",
       0.0, 1.0),
    _p("extent_tol_m", 0.2, "the model extent is lengthened by this at both ends for the "
       "overlap (m)", 0.0, 5.0),
    _p("min_inliers", 4, "a match needs at least this many inlier planes", 2, 1000),
    _p("min_support", 2.0, "... and this inlier support: inliers weighted by reliability "
       "min(1, plane_noise_m / sigma), so a fresh plane counts 1", 0.0, 1000.0),
    _p("track_min_support", 0.5, "... but while tracking, this support (the planes of a long "
       "straight age with the distance walked: a good lock's support decays there)",
       0.0, 1000.0),
    # refinement
    _p("min_fresh_fraction", 0.5, "... and at least this fraction of the fresh planes (weight "
       ">= 0.5: registered in the last few metres) must be inliers", 0.0, 1.0),
    _p("refine_top", 3, "distinct best clusters refined by least squares", 1, 50),
    _p("refine_iterations", 5, "Gauss-Newton iterations (each re-associates)", 1, 50),
    _p("huber_k", 2.0, "Huber threshold of the robust refinement (sigmas)", 0.5, 100.0),
    _p("refine_top_global", 6, "distinct best clusters refined after a global search (its "
       "rivals decide the ambiguity test)", 1, 50),
    _p("extent_constraints", True, "refine with one-sided extent residuals: a detected plane "
       "lies within its wall (chain of collinear walls)"),
    _p("extent_noise_m", 0.1, "noise of a detected plane's extent ends (m)", 0.005, 5.0),
    _p("chain_gap_m", 1.0, "collinear walls with gaps up to this form one chain for the "
       "extent tests (a detector may merge them across a door) (m)", 0.0, 20.0),
    _p("null_sigma_m", 2.0, "a direction the planes constrain worse than this (m at 5 m lever) "
       "is taken from the prior", 0.1, 100.0),
    # ambiguity and temporal logic
    _p("ambiguity_ratio", 0.8, "a distinct rival with at least this fraction of the best "
       "support makes a match ambiguous (no fix)", 0.1, 1.0),
    _p("ambiguity_separation_m", 1.0, "rivals are distinct if their device positions differ "
       "by more than this (m)", 0.05, 100.0),
    _p("ambiguity_separation_deg", 10.0, "... or their headings by more than this (deg)",
       0.1, 180.0),
    _p("confirm_updates", 3, "when lost: consecutive agreeing matches needed to lock", 1, 100),
    _p("switch_updates", 4, "when tracking: updates a clearly better inconsistent match must "
       "win in a row to replace the state", 1, 100),
    _p("lost_after_updates", 6, "when tracking: updates in a row without an acceptable match "
       "before a global relocalization", 1, 1000),
    _p("lost_memory", True, "when lost because the matches stopped fitting (not ended by "
       "the outside sources): the lock's last estimate, carried by VIO with the drift model, "
       "chooses among the candidates as an outside prior does, until its position sigma "
       "exceeds max_prior_sigma_m"),
    _p("gate_chi2", 16.3, "Mahalanobis gate (chi-square) of a match against the propagated "
       "prior", 1.0, 1000.0),
    _p("max_prior_sigma_m", 3.0, "a prior looser than this (m) is dropped for a global "
       "search", 0.1, 100.0),
    _p("drift_xy_m_per_sqrt_m", 0.05, "prior growth: position random walk (m per sqrt(m) "
       "walked)", 0.0, 10.0),
    _p("drift_yaw_deg_per_sqrt_m", 0.3, "prior growth: heading random walk (deg per sqrt(m) "
       "walked)", 0.0, 90.0),
    _p("drift_yaw_deg_per_sqrt_s", 0.02, "prior growth: heading random walk (deg per "
       "sqrt(s))", 0.0, 90.0),
    _p("drift_scale_per_sqrt_m", 0.002, "prior growth: scale random walk (per sqrt(m) "
       "walked)", 0.0, 1.0),
    _p("window_sigmas", 3.0, "local search window in prior sigmas", 0.5, 20.0),
    _p("window_max_m", 3.0, "local search window cap (m)", 0.1, 50.0),
    _p("window_max_yaw_deg", 20.0, "local search heading window cap (deg)", 0.5, 90.0),
    _p("fast_sigma_m", 0.3, "tracking fast path: with a prior tighter than this (m) the "
       "prior is refined directly, no hypotheses", 0.0, 100.0),
    _p("verify_every", 4, "... except every this many updates, which run the full local "
       "search and ambiguity test (1: never the fast path)", 1, 1000),
    _p("fast_min_ratio", 0.7, "a fast-path result with less than this fraction of the last "
       "full search's support triggers the full search", 0.0, 1.0),
    _p("max_fix_sigma_m", 1.0, "a fix is published only when its position sigma is at most "
       "this (m); the correction is published regardless", 0.01, 100.0),
    # outside priors (only to choose among the matcher's own candidates when lost)
    _p("prior_pdr_heading", True, "use the heading of /pdr/odom (pdr_fusion's dead reckoning, "
       "independent of the plane fixes) as a prior when relocalizing"),
    _p("prior_marker_fix", True, "use /marker_locator/fix (a tag sighting, independent of the "
       "plane fixes) as a prior when relocalizing"),
    _p("pdr_yaw_offset_deg", 0.0, "map yaw of pdr_odom's x axis (magnetic east): minus the "
       "magnetic declination for a true-north plan, plus the plan's rotation (deg)",
       -360.0, 360.0),
    _p("prior_heading_sigma_deg", 25.0, "sigma of an outside heading, at least (deg): "
       "magnetometers indoors are poor", 1.0, 180.0),
    _p("prior_position_sigma_m", 1.0, "sigma of an outside position, at least (m)", 0.01,
       100.0),
    _p("prior_max_age_s", 5.0, "outside priors older than this at a match are not used (s)",
       0.0, 600.0),
    _p("prior_decisive_ratio", 100.0, "a prior rules out a candidate whose likelihood under "
       "it is at least this many times smaller than the best-fitting top candidate's (-)",
       1.0, 1e12),
    _p("prior_tie_ratio", 0.9, "... the top candidates: those with at least this fraction of "
       "the best quality (the planes cannot tell them apart) (-)", 0.5, 1.0),
    # model
    _p("index_step_m", 0.5, "spacing of the model's spatial-index samples (m)", 0.05, 10.0),
    _p("min_model_segment_m", 0.1, "model segments shorter than this are ignored (m)",
       0.0, 10.0),
    # lock confirmation
    _p("confirm_new_planes", 3, "when lost: a lock also needs this many planes that came into "
       "view after its hypothesis was first seen to be its inliers, two of them (if 2 or "
       "more) crossing at min_pair_angle_deg or more (0 = off)", 0, 1000),
    # lock watch (outside priors while tracking: only to end a contradicted lock)
    _p("lock_drop_statements", 3, "when tracking: this many distinct outside statements "
       "(/marker_locator/fix positions, headings) that contradict the lock ... (0 = off)",
       0, 1000),
    _p("lock_drop_path_m", 3.0, "... made over at least this distance walked (m) ...", 0.0,
       1000.0),
    _p("lock_drop_p", 0.001, "... each beyond the chi-square gate of this probability, "
       "mutually consistent at it and on a transform distinct from the lock, drop the lock "
       "back to LOST (-)", 1e-9, 0.5),
)


@dataclass(frozen=True)
class Configs:
    """The frozen configurations of the core, built from the parameter values."""

    model: ModelConfig
    match: MatchConfig
    tracker: TrackerConfig
    working: WorkingSetConfig


def configs_from_params(p: Mapping[str, Any]) -> Configs:
    """The core's configuration from resolved parameter values."""
    rad = math.radians
    match = MatchConfig(
        similarity=p["transform_model"] == "similarity",
        min_pair_angle_rad=rad(p["min_pair_angle_deg"]),
        pair_max_spacing_m=p["pair_max_spacing_m"],
        pair_angle_tol_rad=rad(p["pair_angle_tol_deg"]),
        pair_spacing_tol_m=p["pair_spacing_tol_m"],
        inlier_angle_tol_rad=rad(p["inlier_angle_tol_deg"]),
        inlier_dist_tol_m=p["inlier_dist_tol_m"],
        min_overlap=p["min_overlap"],
        extent_tol_m=p["extent_tol_m"],
        max_det_pairs=p["max_det_pairs"],
        max_hypotheses=p["max_hypotheses"],
        refine_top=p["refine_top"],
        refine_top_global=p["refine_top_global"],
        extent_constraints=p["extent_constraints"],
        extent_noise_m=p["extent_noise_m"],
        refine_iterations=p["refine_iterations"],
        huber_k=p["huber_k"],
        scale_prior_sigma=p["scale_prior_sigma"],
        null_sigma_m=p["null_sigma_m"],
        distinct_xy_m=p["ambiguity_separation_m"],
        distinct_yaw_rad=rad(p["ambiguity_separation_deg"]),
        window_sigmas=p["window_sigmas"],
        window_max_m=p["window_max_m"],
        window_max_yaw_rad=rad(p["window_max_yaw_deg"]),
        working_radius_m=p["working_radius_m"],
    )
    tracker = TrackerConfig(
        min_inliers=p["min_inliers"],
        min_support=p["min_support"],
        track_min_support=p["track_min_support"],
        min_fresh_fraction=p["min_fresh_fraction"],
        ambiguity_ratio=p["ambiguity_ratio"],
        confirm_updates=p["confirm_updates"],
        switch_updates=p["switch_updates"],
        lost_after_updates=p["lost_after_updates"],
        lost_memory=p["lost_memory"],
        gate_chi2=p["gate_chi2"],
        max_prior_sigma_m=p["max_prior_sigma_m"],
        xy_rw_m_per_sqrt_m=p["drift_xy_m_per_sqrt_m"],
        yaw_rw_rad_per_sqrt_m=rad(p["drift_yaw_deg_per_sqrt_m"]),
        yaw_rw_rad_per_sqrt_s=rad(p["drift_yaw_deg_per_sqrt_s"]),
        scale_rw_per_sqrt_m=p["drift_scale_per_sqrt_m"],
        fast_sigma_m=p["fast_sigma_m"],
        verify_every=p["verify_every"],
        fast_min_ratio=p["fast_min_ratio"],
        prior_decisive_ratio=p["prior_decisive_ratio"],
        prior_tie_ratio=p["prior_tie_ratio"],
        confirm_new_planes=p["confirm_new_planes"],
        lock_drop_statements=p["lock_drop_statements"],
        lock_drop_path_m=p["lock_drop_path_m"],
        lock_drop_p=p["lock_drop_p"],
        stale_drift_cov=p["stale_drift_cov"],
        stale_drift_per_m=p["plane_drift_per_m"],
    )
    model = ModelConfig(
        min_segment_length_m=p["min_model_segment_m"],
        index_step_m=p["index_step_m"],
        pair_min_angle_rad=max(0.0, match.min_pair_angle_rad - match.pair_angle_tol_rad),
        pair_max_spacing_m=match.pair_max_spacing_m + match.pair_spacing_tol_m,
        chain_gap_m=p["chain_gap_m"],
    )
    working = WorkingSetConfig(
        radius_m=p["working_radius_m"],
        max_planes=p["max_planes"],
        min_length_m=p["min_plane_length_m"],
        max_path_m=p["max_plane_path_m"],
        noise_m=p["plane_noise_m"],
        drift_per_m=p["plane_drift_per_m"],
        reobserved_age_m=p["reobserved_age_m"],
    )
    return Configs(model, match, tracker, working)


@dataclass(frozen=True)
class UpdateRecord:
    """Diagnostics of one match (kept for the benchmark and tests)."""

    stamp_ns: int
    status: str
    mode: str
    state: str
    n_planes: int
    inliers: int
    n_hypotheses: int
    match_s: float  # the match itself (wall clock)
    update_s: float  # working set + match + decision + outputs (wall clock)
    update_cpu_s: float  # the same in CPU time of this thread (immune to other load)
    match_cpu_s: float  # the match itself, CPU time
    prior_sources: tuple[str, ...] = ()  # outside priors handed to this match
    prior_ruled_out: int = 0  # candidates they ruled out
    lock_dropped: bool = False  # the outside sources ended the lock (`priors.LockWatch`)


# --------------------------------------------------------------------------- component
class PlaneMatcherComponent(Component):
    name = "plane_matcher"
    inputs = {
        "/vio/odom": "nav_msgs/msg/Odometry",
        "/vio/planes": "visualization_msgs/msg/MarkerArray",
        "/map/planes": "visualization_msgs/msg/MarkerArray",
        # outside priors (module docstring); both are independent of the plane fixes
        PDR_TOPIC: "nav_msgs/msg/Odometry",
        MARKER_FIX_TOPIC: "geometry_msgs/msg/PoseWithCovarianceStamped",
    }
    # planes are matched at the newest VIO pose at or before their stamp: the pose of the
    # same stamp goes first, whichever reaches the node first live
    wait_for = {"/vio/planes": "/vio/odom"}
    outputs = {
        FIX_TOPIC: "geometry_msgs/msg/PoseWithCovarianceStamped",
        MAP_TO_ODOM_TOPIC: "geometry_msgs/msg/TransformStamped",
    }
    params = PARAMS

    def __init__(self, values: Mapping[str, Any] | None = None,
                 types: msgs.MsgTypes = msgs.ROSBAGS) -> None:
        super().__init__(values, types)
        c = self.config
        self.cfg = configs_from_params(c)
        self.planes = PlaneSet(c["odom_frame"], math.radians(c["line_change_deg"]),
                               c["line_change_m"])
        self.tracker = Tracker(self.cfg.match, self.cfg.tracker,
                               np.random.default_rng(int(c["seed"])))
        # the VIO drift rate the published covariance counts (drift_rate.py)
        self.drift = DriftRateEstimator(c["plane_drift_per_m"], c["drift_pair_m"],
                                        c["drift_average_m"])
        self.model: WallModel | None = None
        self._map_key = b""
        self.model_build_s = 0.0
        self.pose: Pose2D | None = None
        self.path_m = 0.0
        self._pending = False
        self._last_match_ns: int | None = None
        self._planes_ns = 0
        self.records: deque[UpdateRecord] = deque(maxlen=200_000)
        self._said: set[str] = set()
        # outside priors: the latest of each source, and the VIO poses (stamp, x, y, yaw,
        # path) of the last `prior_max_age_s` that carry them to a match
        self._outside: dict[str, OutsidePose] = {}
        self._vio_hist: deque[tuple[int, float, float, float, float]] = deque()

    def _once(self, key: str, text: str) -> None:
        if key not in self._said:
            self._said.add(key)
            self.notice(text)

    # ----------------------------------------------------------------- input
    def handle(self, topic: str, stamp_ns: int, msg: Any) -> list[Output]:
        self.counters.bump(self.counters.received, topic)
        try:
            if topic == "/vio/odom":
                return self._on_odom(msg)
            if topic == "/vio/planes":
                return self._on_planes(stamp_ns, msg)
            if topic == "/map/planes":
                self._on_map(msg)
            if topic in (PDR_TOPIC, MARKER_FIX_TOPIC):
                self._on_outside(topic, msg)
        except (AttributeError, TypeError, ValueError, OverflowError) as exc:
            self.counters.bump(self.counters.dropped, topic)
            self._once(f"bad:{topic}", f"{topic}: malformed message dropped "
                       f"({type(exc).__name__}: {exc}); later ones are counted silently")
        return []

    def _on_map(self, msg: Any) -> None:
        segs, dropped = segments_from_markers(msg)
        if dropped:
            self._once("mapdrop", f"/map/planes: {dropped} markers or point pairs dropped "
                       "(not LINE_LIST ADD, odd point count or non-finite)")
        key = segs.tobytes()
        if self.model is not None and key == self._map_key:
            return  # the same map again (a re-publication): keep the lock
        self._map_key = key
        t0 = time.perf_counter()
        try:
            model = WallModel(segs, self.cfg.model)
        except PlaneMatcherError as exc:
            self.counters.bump(self.counters.dropped, "/map/planes")
            self._once("nomap", f"/map/planes: {exc}; not matching")
            return
        self.model_build_s = time.perf_counter() - t0
        self.model = model
        self.tracker.reset()

    def _on_odom(self, msg: Any) -> list[Output]:
        pose = odom_to_pose2d(msg)
        if pose is None:
            self.counters.bump(self.counters.dropped, "/vio/odom")
            return []
        if self.pose is not None:
            step = math.hypot(pose.x - self.pose.x, pose.y - self.pose.y)
            if step <= MAX_VIO_STEP_M:
                self.path_m += step
            else:  # a reset: positions before it are in another frame
                self.tracker.forget_memory()
        self.pose = pose
        self._remember_vio(pose)
        return self._maybe_match()

    # ----------------------------------------------------------------- outside priors
    def _remember_vio(self, pose: Pose2D) -> None:
        hist = self._vio_hist
        if hist and pose.stamp_ns <= hist[-1][0]:
            return  # out of order: the history stays sorted
        hist.append((pose.stamp_ns, pose.x, pose.y, pose.yaw_rad, self.path_m))
        keep_ns = int((self.config["prior_max_age_s"] + self.config["max_vio_age_s"]) * 1e9)
        while len(hist) > 2 and hist[1][0] < pose.stamp_ns - keep_ns:
            hist.popleft()

    def _vio_at(self, stamp_ns: int) -> tuple[float, float, float, float] | None:
        """The VIO pose (x, y, yaw, path) at `stamp_ns`, interpolated between the poses
        around it; outside the history or across a gap longer than `max_vio_age_s`, the
        nearest pose if it is at most that far; else None."""
        hist = self._vio_hist
        if not hist:
            return None
        max_ns = int(self.config["max_vio_age_s"] * 1e9)
        i = len(hist) - 1
        while i > 0 and hist[i][0] > stamp_ns:
            i -= 1
        a = hist[i]
        b = hist[i + 1] if i + 1 < len(hist) and a[0] <= stamp_ns else None
        if b is None or b[0] - a[0] > max_ns:
            near = a if b is None or stamp_ns - a[0] <= b[0] - stamp_ns else b
            return near[1:] if abs(stamp_ns - near[0]) <= max_ns else None
        f = (stamp_ns - a[0]) / max(b[0] - a[0], 1)
        yaw = a[3] + f * float(wrap_angle(b[3] - a[3]))
        return (a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]), float(wrap_angle(yaw)),
                a[4] + f * (b[4] - a[4]))

    def _on_outside(self, topic: str, msg: Any) -> None:
        c = self.config
        if topic == PDR_TOPIC:
            if not c["prior_pdr_heading"]:
                return
            got = pdr_heading_from_odom(msg, math.radians(c["pdr_yaw_offset_deg"]))
        else:
            if not c["prior_marker_fix"]:
                return
            if str(msg.header.frame_id) != c["map_frame"]:
                self.counters.bump(self.counters.dropped, topic)
                self._once("priorframe", f"{topic}: a fix in frame '{msg.header.frame_id}', "
                           f"not '{c['map_frame']}', is dropped (counted)")
                return
            got = outside_pose_from_fix(msg)
        if got is None:
            self.counters.bump(self.counters.dropped, topic)
            self._once(f"badprior:{topic}", f"{topic}: a prior with a non-finite or invalid "
                       "pose or covariance is dropped; later ones are counted silently")
            return
        self._outside[topic] = got

    def outside_prior(self, pose: Pose2D) -> OutsidePrior | None:
        """What the outside priors say about `map <- odom` at `pose`: each source's latest
        statement at most `prior_max_age_s` old, carried through the VIO pose at its stamp
        (priors.py), its variance at least the configured sigmas and grown by the
        tracker's drift model over the distance walked and the time since."""
        c, tc = self.config, self.cfg.tracker
        max_ns = int(c["prior_max_age_s"] * 1e9)
        var_h = math.radians(c["prior_heading_sigma_deg"]) ** 2
        var_p = c["prior_position_sigma_m"] ** 2
        terms: list[Term] = []
        sources: list[str] = []
        for topic, op in self._outside.items():
            age_ns = pose.stamp_ns - op.stamp_ns
            if abs(age_ns) > max_ns:
                continue
            at = self._vio_at(op.stamp_ns)
            if at is None:
                continue
            ox, oy, oyaw, opath = at
            dd = abs(self.path_m - opath)
            dt = abs(age_ns) / 1e9
            n0 = len(terms)
            if op.yaw_rad is not None:
                var = max(var_h, op.yaw_var) if math.isfinite(op.yaw_var) else var_h
                var += tc.yaw_rw_rad_per_sqrt_m**2 * dd + tc.yaw_rw_rad_per_sqrt_s**2 * dt
                if var < PRIOR_UNKNOWN_VAR:
                    terms.append(HeadingTerm(float(wrap_angle(op.yaw_rad - oyaw)), var,
                                             (topic, "yaw", op.stamp_ns)))
            if op.xy is not None and op.xy_cov is not None:
                w, v = np.linalg.eigh(op.xy_cov)
                cov = (v * np.maximum(w, var_p)) @ v.T + np.eye(2) * tc.xy_rw_m_per_sqrt_m**2 * dd
                terms.append(PointTerm(np.array([ox, oy]), np.array(op.xy), cov,
                                       (topic, "xy", op.stamp_ns)))
            if len(terms) > n0:
                sources.append(topic)
        return OutsidePrior(tuple(terms), tuple(sources)) if terms else None

    def _on_planes(self, stamp_ns: int, msg: Any) -> list[Output]:
        before = self.planes.dropped
        self.planes.apply_message(msg, stamp_ns, self.path_m)
        if self.planes.dropped > before:
            self.counters.dropped["/vio/planes markers"] = self.planes.dropped
            self._once("planedrop", "/vio/planes: markers that break the contract are dropped "
                       f"and counted ({', '.join(sorted(self.planes.drops))} so far)")
        self._pending = True
        self._planes_ns = markers_stamp_ns(msg, stamp_ns)
        return self._maybe_match()

    # ----------------------------------------------------------------- matching
    def _maybe_match(self) -> list[Output]:
        if not self._pending or self.pose is None:
            return []
        if self.model is None:
            self._once("waitmap", "waiting for /map/planes: planes are kept, not matched yet")
            return []
        now = self.pose.stamp_ns
        ahead_ns = self._planes_ns - now
        if ahead_ns > CLOCK_MISMATCH_NS:
            self._once("clocks", "/vio/planes stamps are far ahead of /vio/odom stamps "
                       "(different clocks?): matching at the latest VIO pose regardless")
        elif ahead_ns > int(self.config["max_vio_age_s"] * 1e9):
            return []  # the VIO pose is too old for this planes update: wait for the next
        interval_ns = int(self.config["match_interval_s"] * 1e9)
        if self._last_match_ns is not None and now - self._last_match_ns < interval_ns:
            return []
        self._pending = False
        self._last_match_ns = now
        return self._match(self.pose, self.model)

    def _match(self, pose: Pose2D, model: WallModel) -> list[Output]:
        t0 = time.perf_counter()
        c0 = time.thread_time()
        anchor = np.array([pose.x, pose.y])
        dets = working_set(self.planes, anchor, self.path_m, self.cfg.working)
        if self.config["drift_pair_m"] > 0.0:
            dets.drift_scale = self.drift.scale
        outside = self.outside_prior(pose)  # to choose when lost, to watch the lock
        rate = self.drift.rate_per_m if self.config["drift_pair_m"] > 0.0 else None
        dec = self.tracker.update(dets, model, anchor, self.path_m, pose.stamp_ns / 1e9,
                                  outside, rate)
        if dec.accepted and dec.x is not None:
            self.drift.add(self.path_m, anchor, dec.x)
        elif dec.state == LOST:
            self.drift.reset_pairs()
        outs = self._outputs(pose, dec) if dec.accepted else []
        self.records.append(UpdateRecord(
            pose.stamp_ns, dec.status, dec.mode, dec.state, dec.n_planes, dec.inliers,
            dec.n_hypotheses, dec.match_s, time.perf_counter() - t0, time.thread_time() - c0,
            dec.match_cpu_s, outside.sources if outside is not None else (),
            dec.prior_ruled_out, dec.lock_dropped))
        for o in outs:
            self.counters.bump(self.counters.emitted, o.topic)
        return outs

    def _outputs(self, pose: Pose2D, dec: Decision) -> list[Output]:
        """The correction and (when tight enough) the fix of an accepted decision."""
        if dec.transform is None or dec.x is None or dec.cov is None:
            return []
        t = dec.transform
        rigid = t.rigid_at(np.array([pose.x, pose.y]))
        yaw = float(wrap_angle(rigid.yaw_rad))
        q_corr = quat_from_yaw(yaw)
        cov = dec.cov
        pos_cov = 0.5 * (cov[:2, :2] + cov[:2, :2].T)
        vals = [rigid.tx, rigid.ty, yaw, float(dec.x[0]), float(dec.x[1]), *cov[:3, :3].ravel()]
        if not all(math.isfinite(v) for v in vals):
            self.counters.bump(self.counters.dropped, "non-finite estimate")
            return []
        stamp, mf, of = pose.stamp_ns, self.config["map_frame"], self.config["odom_frame"]
        outs = [Output(MAP_TO_ODOM_TOPIC, msgs.transform_stamped(
            stamp, mf, of, (rigid.tx, rigid.ty, 0.0), q_corr, self.types))]
        sigma_xy = math.sqrt(max(float(np.linalg.eigvalsh(pos_cov).max()), 0.0))
        if sigma_xy > self.config["max_fix_sigma_m"]:
            return outs
        c6 = np.diag([0.0, 0.0, UNKNOWN_VAR, UNKNOWN_VAR, UNKNOWN_VAR, 0.0])
        c6[0:2, 0:2] = pos_cov + np.eye(2) * MIN_POS_VAR
        c6[5, 5] = max(float(cov[2, 2]), 0.0) + MIN_YAW_VAR
        c6[0:2, 5] = c6[5, 0:2] = cov[0:2, 2]
        quat = _quat_mul(q_corr, pose.quat)  # q_map_base = q_map_odom * q_odom_base
        outs.append(Output(FIX_TOPIC, msgs.pose_with_covariance_stamped(
            stamp, mf, (float(dec.x[0]), float(dec.x[1]), pose.z), quat, c6, self.types)))
        return outs
