"""Plane-level matching: detected floor segments (in `odom`) against the wall model (in
`map`) by RANSAC over pairs of non-parallel segments, then least-squares refinement (ROS-free).

The estimated transform maps odom points into the map, p_map = T(p_odom) = s R(yaw) p + t.
It is handled in *anchored* parameters x = (cx, cy, yaw, ln s) about an anchor point a in
odom (the device position): T(p) = e^ls R(yaw) (p - a) + c, so c is the device position in
the map and yaw / scale act about the device. This keeps the normal equations well
conditioned however far the odom origin is, and makes the covariance of c directly the
position covariance of the fix.

One call of `match`:

1. pairs of detected segments whose lines differ by at least `min_pair_angle` and whose
   distance is at most `pair_max_spacing` are drawn (weighted by length / noise);
2. for each, pairs of model segments whose angle difference matches within
   `pair_angle_tol` and whose spacing range admits the detected spacing: from the pair
   table over the whole map (global search), or from the model segments each detection
   can reach under the prior (local search);
3. each pair of pairs gives a transform: the rotation from the two line-angle differences,
   the translation from the two lines' intersection points (`_solve_pairs`);
4-6. hypotheses are clustered, each cluster is scored: every detection is transformed and
   compared with its candidate model segments; it is an inlier of its best one when the
   angle deviation, the distance and the overlap of extents pass their gates (`_quality`);
7. clusters are ranked by inlier count, ties broken by total quality; the best few are
   refined by robust Gauss-Newton on all inliers (`refine`; a global search refines its
   first clusters together, `refine_many`, with the same results), with a covariance from
   the residuals; refined candidates are returned best first.

Ambiguity (`rival`) and the use of the prior over time are decided by the caller
(`tracker.Tracker`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from indoorloc_core.geometry import wrap_angle

from . import segments as sg
from .model import WallModel
from .segments import BoolArray, FloatArray, IntArray, Sim2, anchored_offset

#: variance given to directions no measurement and no prior constrains (scaled units, m^2)
UNCONSTRAINED_VAR = 1e6
#: a detection at least this reliable (weight) counts as fresh: registered recently
FRESH_WEIGHT = 0.5


@dataclass(frozen=True)
class MatchConfig:
    """Matching parameters (built from the component's ParamSpecs; see the YAML)."""

    similarity: bool = False
    """Estimate the scale too (a 2D similarity) instead of a rigid transform."""
    min_pair_angle_rad: float = math.radians(45.0)
    pair_max_spacing_m: float = 6.0
    pair_angle_tol_rad: float = math.radians(5.0)
    pair_spacing_tol_m: float = 0.5
    inlier_angle_tol_rad: float = math.radians(5.0)
    inlier_dist_tol_m: float = 0.3
    min_overlap: float = 0.5
    extent_tol_m: float = 0.2
    max_det_pairs: int = 12
    max_hypotheses: int = 400
    max_candidates: int = 6
    knn: int = 8
    fast_knn: int = 4
    """Tracking fast path: nearest model segments per query point ..."""
    fast_iterations: int = 2
    """... and Gauss-Newton iterations (it starts at the prior, already close)."""
    preempt_dets: int = 10
    preempt_keep: int = 48
    refine_top: int = 3
    refine_top_global: int = 6
    """A global search refines more clusters: its rivals decide the ambiguity test."""
    refine_min_ratio: float = 0.5
    """Runner-up clusters scoring below this fraction of the best refined quality are not
    refined (they cannot become rivals)."""
    refine_iterations: int = 5
    huber_k: float = 2.0
    scale_prior_sigma: float = 0.05
    null_sigma_m: float = 2.0
    lever_m: float = 5.0
    cluster_xy_m: float = 0.2
    cluster_yaw_rad: float = math.radians(2.0)
    distinct_xy_m: float = 1.0
    distinct_yaw_rad: float = math.radians(10.0)
    window_sigmas: float = 3.0
    window_max_m: float = 3.0
    window_max_yaw_rad: float = math.radians(20.0)
    working_radius_m: float = 20.0
    extent_constraints: bool = True
    """Refine with the one-sided extent residuals (a detection lies within its wall)."""
    extent_noise_m: float = 0.1

    @property
    def dof(self) -> int:
        """Free parameters: (cx, cy, yaw) or (cx, cy, yaw, ln s)."""
        return 4 if self.similarity else 3


class Detections:
    """The detected segments used in one match (in odom), with a noise level each."""

    def __init__(self, segs: FloatArray, sigma_m: FloatArray | float = 0.05,
                 keys: tuple[object, ...] = (), drift_m: FloatArray | float = 0.0) -> None:
        self.segs = sg.as_segments(segs)
        self.m = int(self.segs.shape[0])
        self.sigma_m = np.broadcast_to(np.asarray(sigma_m, dtype=np.float64), (self.m,)).copy()
        # the part of sigma_m that is VIO drift since the plane was registered: shared by
        # all planes as drift rate x their age, not independent (the published covariance)
        self.drift_m = np.minimum(
            np.broadcast_to(np.asarray(drift_m, dtype=np.float64), (self.m,)), self.sigma_m)
        # the measured drift rate over the one in drift_m (`drift_rate.py`): the published
        # covariance counts the shared drift as drift_scale x drift_m; nothing else uses it
        self.drift_scale = 1.0
        self.keys = keys
        self.a = self.segs[:, 0:2]
        self.b = self.segs[:, 2:4]
        self.length = sg.lengths(self.segs)
        self.angle = sg.line_angles(self.segs)
        self.dir = sg.directions(self.segs)
        self.mid = sg.midpoints(self.segs)
        self.set_reference_sigma(float(self.sigma_m.min()) if self.m else 1.0)
        self._quarter: dict[bool, FloatArray] = {}

    def set_reference_sigma(self, sigma_ref_m: float) -> None:
        """Reliability weights relative to a reference noise (the fresh-plane noise):
        w = min(1, sigma_ref / sigma). A plane registered long ago, whose position VIO
        drift has blurred, counts less in the support."""
        self.sigma_ref = max(float(sigma_ref_m), 1e-6)
        self.weight = np.minimum(1.0, self.sigma_ref / np.maximum(self.sigma_m, 1e-6))

    def quarter_points(self, midpoint: bool = False) -> FloatArray:
        """(2M, 2) the points a quarter inwards from the first, then the second endpoints;
        with `midpoint`, (3M, 2) followed by the midpoints (computed once)."""
        if midpoint not in self._quarter:
            q = [0.75 * self.a + 0.25 * self.mid, 0.75 * self.b + 0.25 * self.mid]
            if midpoint:
                q.append(self.mid)
            self._quarter[midpoint] = np.vstack(q)
        return self._quarter[midpoint]

    def subset(self, idx: IntArray) -> Detections:
        """The detections `idx` (keys kept when present)."""
        keys = tuple(self.keys[int(i)] for i in idx) if self.keys else ()
        out = Detections(self.segs[idx], self.sigma_m[idx], keys, self.drift_m[idx])
        out.set_reference_sigma(self.sigma_ref)
        out.drift_scale = self.drift_scale
        return out


@dataclass(frozen=True)
class Prior:
    """A Gaussian on the anchored parameters (4,) / (4, 4) about the current anchor."""

    x: FloatArray
    cov: FloatArray


@dataclass(frozen=True, eq=False)
class Candidate:
    """A refined transform hypothesis."""

    x: FloatArray  # (4,) anchored parameters (ln s = 0 when rigid)
    cov: FloatArray  # (4, 4) posterior covariance (the prior fills unconstrained directions)
    cov_batch: FloatArray  # (4, 4) from this match's detections alone (gating)
    inliers: int  # number of inlier detections
    quality: float  # sum of w_i q_i over the inliers
    assoc: IntArray  # (M,) model segment of each detection, -1 for outliers
    support: float  # sum of the inliers' reliability weights w_i
    null_dims: int  # directions this match's detections do not constrain
    chi2_red: float
    votes: int = 0
    fresh: int = 0  # detections with reliability weight >= FRESH_WEIGHT ...
    fresh_inliers: int = 0  # ... and how many of them are inliers
    fix_args: tuple[Any, ...] | None = None  # what `cov_fix` is computed from (refine)

    @cached_property
    def cov_fix(self) -> FloatArray | None:
        """(4, 4) the covariance a fix publishes (`_published_cov_sc`), None without
        `fix_args`; computed once, when first asked for."""
        if self.fix_args is None:
            return None
        a_cov, prior_sc, null_thr, rows, chi2_red, dsc, drift_m, inv_d, similarity, \
            drift_scale = self.fix_args
        f = a_cov.shape[0]
        out = np.zeros((4, 4))
        out[:f, :f] = inv_d @ _published_cov_sc(a_cov, prior_sc, null_thr, rows, chi2_red,
                                                dsc, drift_m, drift_scale) @ inv_d
        if not similarity:
            out[3, 3] = 1e-12
        return out

    def fresh_position_information(self, fresh: BoolArray) -> FloatArray:
        """(2, 2) the information on the device position (map frame, m^-2) of the rows of
        the detections `fresh` (M,) that the covariance keeps (`refine`'s line rows and
        two-sided extent rows, with the estimate's weights / kappa), the heading taken as
        known; zeros without rows."""
        if self.fix_args is None or self.fix_args[3] is None:
            return np.zeros((2, 2))
        _, jac, w, _, in_cov, _, row_det = self.fix_args[3]
        sel = in_cov & np.asarray(fresh, dtype=bool)[row_det]
        j = jac[sel, 0:2]
        return np.asarray((j.T * (w[sel] / max(1.0, self.chi2_red))) @ j, dtype=np.float64)

    @property
    def fresh_fraction(self) -> float:
        """Fraction of the fresh detections that are inliers (1 when there are none)."""
        return self.fresh_inliers / self.fresh if self.fresh else 1.0

    def transform(self, anchor_xy: FloatArray) -> Sim2:
        return Sim2.from_anchored(self.x, anchor_xy)

    @property
    def sigma_xy_m(self) -> float:
        """Largest standard deviation of the anchor position (m)."""
        return float(math.sqrt(max(float(np.linalg.eigvalsh(self.cov[:2, :2]).max()), 0.0)))


@dataclass(frozen=True)
class MatchResult:
    mode: str  # "global" | "local" | "none"
    candidates: tuple[Candidate, ...]
    n_hypotheses: int = 0
    n_clusters: int = 0

    @property
    def best(self) -> Candidate | None:
        return self.candidates[0] if self.candidates else None


# --------------------------------------------------------------------------- helpers
def _transform_points(
    x: FloatArray, anchor: FloatArray, pts: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Anchored hypotheses x (H, 4) applied to points (M, 2): (H, M) arrays X, Y of
    p' = e^ls R(yaw) (p - a) + c."""
    s = np.exp(x[:, 3])[:, None]
    c, sn = np.cos(x[:, 2])[:, None], np.sin(x[:, 2])[:, None]
    rx = (pts[:, 0] - anchor[0])[None, :]
    ry = (pts[:, 1] - anchor[1])[None, :]
    return s * (c * rx - sn * ry) + x[:, 0:1], s * (sn * rx + c * ry) + x[:, 1:2]


def _transform_ends(
    x: FloatArray, anchor: FloatArray, pa: FloatArray, pb: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """`_transform_points` of both endpoint arrays: (X1, Y1, X2, Y2)."""
    x1, y1 = _transform_points(x, anchor, pa)
    x2, y2 = _transform_points(x, anchor, pb)
    return x1, y1, x2, y2


def _tolerances(
    cfg: MatchConfig, dist_tol_m: float | None = None, angle_tol_rad: float | None = None,
    extent_tol_m: float | None = None,
) -> tuple[float, float, float]:
    """(tol_d, sin tol_a, extent tol) of `_quality_rows` (the config's unless given)."""
    tol_d = cfg.inlier_dist_tol_m if dist_tol_m is None else dist_tol_m
    tol_a = cfg.inlier_angle_tol_rad if angle_tol_rad is None else angle_tol_rad
    sin_tol = math.sin(min(tol_a, 0.5 * math.pi - 1e-6))
    ext = cfg.extent_tol_m if extent_tol_m is None else extent_tol_m
    return tol_d, sin_tol, ext


def _quality(
    model: WallModel, cfg: MatchConfig, x1: FloatArray, y1: FloatArray, x2: FloatArray,
    y2: FloatArray, k: IntArray, dist_tol_m: float | None = None,
    angle_tol_rad: float | None = None, extent_tol_m: float | None = None,
) -> tuple[FloatArray, FloatArray]:
    """`_quality_rows` for model segment indices `k` (-1 = none), broadcast with the
    endpoint arrays."""
    valid = k >= 0
    tol_d, sin_tol, ext = _tolerances(cfg, dist_tol_m, angle_tol_rad, extent_tol_m)
    return _quality_rows(model.pack_t[:, np.where(valid, k, 0)], valid, x1, y1, x2, y2,
                         tol_d, sin_tol, ext, cfg.min_overlap)


def _quality_rows(
    pc: FloatArray, valid: BoolArray | None, x1: FloatArray, y1: FloatArray, x2: FloatArray,
    y2: FloatArray, tol_d: float, sin_tol: float, ext: float, min_overlap: float,
    length_ext: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Score transformed detections (endpoints p1 = (x1, y1), p2 = (x2, y2)) against model
    rows `pc` (`WallModel.pack_t[:, k]`, gathered: pc[i] is quantity i of the rows, one
    contiguous array each; `valid` marks real ones, None = all). Returns (quality,
    distance). Against a model segment (unit direction u, normal n, line n . p = c, chain
    extent [s0, s0 + L] along u):

        e_i  = n . p_i - c                       endpoint distances to the model line
        d    = sqrt((e_1^2 + e_2^2) / 2)
        sa   = |v x u|, v = (p2 - p1) / |p2 - p1|  sine of the angle between the lines
        ov   = |[lo, hi] n [-tol, L + tol]| / (hi - lo),  lo/hi = min/max(u . p_i - s0)
        q    = (1 - sa / sin tol_a) (1 - d / tol_d) ov   if sa < sin tol_a, d < tol_d and
                                                         ov >= min_overlap, else 0

    q = 0 marks a rejected pairing, so the max over candidates is the detection's best
    segment and q > 0 an inlier. The product of the two deviations is the paper's score;
    the overlap factor stops a short detection from matching the far end of a long wall
    (the extent is the segment's chain of collinear segments, see `WallModel`).
    Tolerances: `_tolerances`; `length_ext` = L + tol when the caller has it already."""
    nx, ny, c0, ux, uy, s0 = pc[0], pc[1], pc[2], pc[3], pc[4], pc[5]
    e1 = nx * x1 + ny * y1 - c0
    e2 = nx * x2 + ny * y2 - c0
    d = np.sqrt(0.5 * (e1 * e1 + e2 * e2))
    vx, vy = x2 - x1, y2 - y1
    vn = np.maximum(np.sqrt(vx * vx + vy * vy), 1e-9)
    sa = np.abs(vx * uy - vy * ux) / vn
    t1 = ux * x1 + uy * y1 - s0
    t2 = ux * x2 + uy * y2 - s0
    lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
    inside = np.minimum(hi, pc[6] + ext if length_ext is None else length_ext) - np.maximum(
        lo, -ext)
    ov = np.maximum(inside, 0.0) / np.maximum(hi - lo, 1e-6)
    ok = (sa < sin_tol) & (d < tol_d) & (ov >= min_overlap)
    if valid is not None:
        ok &= valid
    q = np.where(ok, (1.0 - sa / sin_tol) * (1.0 - d / tol_d) * np.minimum(ov, 1.0), 0.0)
    return q, d


def _best_rows(
    x: FloatArray, pa: FloatArray, pb: FloatArray, model: WallModel, cfg: MatchConfig,
    anchor: FloatArray, cand: IntArray,
) -> tuple[FloatArray, IntArray]:
    """Per (hypothesis, detection) the best quality (H, M) and its model segment (H, M)
    (-1 for an outlier): the detections' endpoints `pa`, `pb` (M, 2) under hypotheses x
    (H, 4) against candidates `cand`, (M, K) or (H, M, K). Only the valid candidates are
    evaluated (about a third in a global search: fewer than k sample points are within
    reach); q = 0 elsewhere, as `_quality_rows` gives for a missing one."""
    x1, y1, x2, y2 = _transform_ends(x, anchor, pa, pb)
    h, m = x1.shape
    kc = cand.shape[-1]
    k = np.broadcast_to(cand, (h, m, kc)).reshape(-1)
    sel = np.flatnonzero(k >= 0)
    q = np.zeros(k.size)
    if sel.size:
        hm = sel // kc
        tol_d, sin_tol, ext = _tolerances(cfg)
        q[sel] = _quality_rows(model.pack_t[:, k[sel]], None, x1.reshape(-1)[hm],
                               y1.reshape(-1)[hm], x2.reshape(-1)[hm], y2.reshape(-1)[hm],
                               tol_d, sin_tol, ext, cfg.min_overlap)[0]
    best = np.argmax(q.reshape(h * m, kc), axis=1) + np.arange(h * m) * kc  # flat index
    qbest = q[best].reshape(h, m)
    return qbest, np.where(qbest > 0.0, k[best].reshape(h, m), -1)


def _support(qbest: FloatArray, weight: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per hypothesis the inlier support and the total quality of (H, M) best qualities
    (`weight`: the detections' reliability weights)."""
    w = weight[None, :]
    return ((qbest > 0.0) * w).sum(axis=1), (qbest * w).sum(axis=1)


def score(
    x: FloatArray, dets: Detections, model: WallModel, cfg: MatchConfig, anchor: FloatArray,
    cand: IntArray,
) -> tuple[FloatArray, FloatArray, FloatArray, IntArray]:
    """Score hypotheses x (H, 4) with candidate model segments `cand`, (M, K) shared by all
    hypotheses or (H, M, K) per hypothesis. Returns per hypothesis the inlier support
    (H,) = sum of the inliers' reliability weights, and the total quality (H,) = sum of
    w_i q_i, and per (hypothesis, detection) the best quality (H, M) and the best model
    segment (H, M) (-1 for an outlier)."""
    qbest, kbest = _best_rows(x, dets.a, dets.b, model, cfg, anchor, cand)
    count, qsum = _support(qbest, dets.weight)
    return count, qsum, qbest, kbest


def distinct(x1: FloatArray, x2: FloatArray, cfg: MatchConfig) -> bool:
    """Are two anchored transforms far apart in pose at the anchor (position or yaw)?"""
    dxy = math.hypot(float(x1[0] - x2[0]), float(x1[1] - x2[1]))
    dyaw = abs(float(wrap_angle(float(x1[2] - x2[2]))))
    return dxy > cfg.distinct_xy_m or dyaw > cfg.distinct_yaw_rad


def rival(best: Candidate, others: tuple[Candidate, ...] | list[Candidate],
          ratio: float, cfg: MatchConfig) -> Candidate | None:
    """The ambiguity test: the first other candidate that is far from `best` in pose
    (`distinct`) yet close in support (quality >= ratio * best quality), or None."""
    for o in others:
        if o is best:
            continue
        if distinct(best.x, o.x, cfg) and o.quality >= ratio * best.quality:
            return o
    return None


def _plane_ids(dets: Detections) -> list[object]:
    """A stable identity per detection: its key when the caller gives keys (the live plane
    ids), otherwise its segment (rounded to 1 mm: the same plane in the same odom place)."""
    if dets.keys:
        return list(dets.keys)
    return [tuple(np.round(s, 3).tolist()) for s in dets.segs]


class LockEvidence:
    """Evidence that a relocalization candidate has *predicted* planes, not only fitted the
    ones it was found on (the lock's confirmation over new planes).

    Re-matching the same planes a few times while standing or walking a metre is no new
    evidence: a wrong place that fits a short stretch of corridor keeps fitting it. What
    separates the right place from a look-alike is that planes which come into view
    *later*, after VIO has carried the hypothesis along, still lie on its walls. Each
    candidate of the top group is followed over the updates (`observe`): it continues a
    followed hypothesis when it is not `distinct` from that hypothesis carried rigidly to
    the new device position by VIO, c' = c + s R(yaw) (a' - a); the planes present when a
    hypothesis was first seen are its base, and its `new planes` are the distinct planes
    outside the base that it has explained as inliers since. A hypothesis not seen in an
    update is forgotten.

    New planes that are all parallel (the walls of one corridor) say nothing along their
    common direction, so a look-alike shifted along a corridor predicts them as well as the
    true place: `crosses` tells whether a candidate's new planes include two whose lines
    differ by at least a given angle (three independent lines fix x, y and yaw)."""

    def __init__(self) -> None:
        # followed hypotheses: (x, anchor, base plane ids, new plane ids explained)
        self.followed: list[tuple[FloatArray, FloatArray, set[object], set[object]]] = []
        # each plane's line angle in odom (rad, the last seen), and the new plane ids of
        # each candidate of the last `observe`
        self.angle: dict[object, float] = {}
        self.last_new: list[set[object]] = []

    def reset(self) -> None:
        self.followed = []
        self.angle = {}
        self.last_new = []

    def observe(self, cands: list[Candidate] | tuple[Candidate, ...], dets: Detections,
                anchor: FloatArray, cfg: MatchConfig) -> list[int]:
        """Follow the candidates of one update (anchored at `anchor`) over `dets`; returns
        the number of new planes each has explained (0 for a hypothesis seen first now)."""
        ids = _plane_ids(dets)
        self.angle.update(zip(ids, dets.angle.tolist()))
        anchor = np.asarray(anchor, dtype=np.float64).reshape(2)
        carried = [(_carry(x, a, anchor), base, new) for x, a, base, new in self.followed]
        out: list[int] = []
        nxt: list[tuple[FloatArray, FloatArray, set[object], set[object]]] = []
        used: set[int] = set()
        for c in cands:
            j = next((k for k, (xp, _, _) in enumerate(carried)
                      if k not in used and not distinct(xp, c.x, cfg)), None)
            if j is None:
                base, new = set(ids), set()
            else:
                used.add(j)
                base, new = carried[j][1], set(carried[j][2])
                new |= {ids[i] for i in np.flatnonzero(np.asarray(c.assoc) >= 0)
                        if i < len(ids)} - base
            nxt.append((c.x.copy(), anchor.copy(), base, new))
            out.append(len(new))
        self.followed = nxt
        self.last_new = [n for _, _, _, n in nxt]
        # only new planes' angles are ever asked for (each was refreshed when it was added)
        keep: set[object] = set().union(*self.last_new)
        self.angle = {p: v for p, v in self.angle.items() if p in keep}
        return out

    def crosses(self, k: int, min_angle_rad: float) -> bool:
        """Whether the new planes of candidate k of the last `observe` include two whose
        lines differ by at least min_angle_rad (directions modulo pi)."""
        if k >= len(self.last_new):
            return False
        a = np.array([self.angle[p] for p in self.last_new[k]])
        if a.size < 2:
            return False
        d = np.abs(sg.line_angle_diff(a[:, None], a[None, :]))
        return bool(np.any(d >= min_angle_rad))


def _carry(x: FloatArray, a0: FloatArray, a1: FloatArray) -> FloatArray:
    """Anchored parameters x about a0 moved to the anchor a1 (the same transform)."""
    out = np.asarray(x, dtype=np.float64).copy()
    out[0:2] += anchored_offset(x, a0, a1)
    return out


def mahalanobis2(c: Candidate, prior: Prior, cfg: MatchConfig) -> float:
    """Squared Mahalanobis distance of a candidate from the prior over the free
    parameters: d^2 = dx^T (Sigma_match + P)^-1 dx (yaw difference wrapped); directions the
    match does not constrain carry a huge Sigma_match and so do not count."""
    f = slice(0, cfg.dof)
    dx = (c.x - prior.x)[f].copy()
    dx[2] = float(wrap_angle(float(dx[2])))
    s = c.cov_batch[f, f] + prior.cov[f, f]
    try:
        return float(dx @ np.linalg.solve(s, dx))
    except np.linalg.LinAlgError:
        return math.inf


# --------------------------------------------------------------------------- hypotheses
def _det_pairs(dets: Detections, cfg: MatchConfig, rng: np.random.Generator
               ) -> tuple[IntArray, IntArray]:
    """Step 1: up to `max_det_pairs` pairs (i, j) of detections whose lines differ by at
    least `min_pair_angle` and whose distance is at most `pair_max_spacing`, drawn without
    replacement with probability proportional to w_i w_j, w = length / sigma."""
    i, j = np.triu_indices(dets.m, k=1)
    # |sin| of the angle between the lines: |u_i x u_j| >= sin(min_pair_angle)
    cross = np.abs(dets.dir[i, 0] * dets.dir[j, 1] - dets.dir[i, 1] * dets.dir[j, 0])
    # a lower bound of the segments' distance: |m_i - m_j| - (L_i + L_j) / 2
    dm = np.hypot(dets.mid[i, 0] - dets.mid[j, 0], dets.mid[i, 1] - dets.mid[j, 1])
    ok = (cross >= math.sin(cfg.min_pair_angle_rad)) & (
        dm - 0.5 * (dets.length[i] + dets.length[j]) <= cfg.pair_max_spacing_m)
    i, j = i[ok], j[ok]
    if i.size == 0:
        return i.astype(np.int64), j.astype(np.int64)
    w = dets.length / dets.sigma_m
    p = w[i] * w[j]
    n = min(4 * cfg.max_det_pairs, int(i.size))
    if i.size > n:  # a weighted draw, then the exact distance test on the drawn pairs
        pick = rng.choice(i.size, size=n, replace=False, p=p / p.sum())
        i, j = i[pick], j[pick]
    ok = sg.segment_distances(dets.segs[i], dets.segs[j]) <= cfg.pair_max_spacing_m
    i, j = i[ok][: cfg.max_det_pairs], j[ok][: cfg.max_det_pairs]
    return i.astype(np.int64), j.astype(np.int64)


def _solve_pairs(
    dets: Detections, model: WallModel, anchor: FloatArray, d1: IntArray, d2: IntArray,
    k1: IntArray, k2: IntArray, xm: FloatArray, ls: float,
    xd_ok: tuple[FloatArray, BoolArray] | None = None,
) -> tuple[FloatArray, BoolArray]:
    """Step 3: the transform of each pair of line pairs (d1 -> k1, d2 -> k2), rows aligned.

    Rotation: each line pair gives yaw modulo pi, psi_1 = wrap_pi(phi_k1 - theta_d1),
    psi_2 = wrap_pi(phi_k2 - theta_d2); they must agree (the angle differences match), and
    yaw = psi_1 + wrap_pi(psi_2 - psi_1) / 2. Both yaw and yaw + pi are returned (the two
    lines alone cannot tell them apart; the extents can, in the scoring).
    Translation: the intersection X_d of the detected lines maps onto the intersection X_m
    of the model lines, T(X_d) = X_m, so c = X_m - s R(yaw) (X_d - a).
    Returns (2Q, 4) anchored parameters and the (2Q,) mask of solvable rows. `xd_ok`: the
    detected lines' intersections and their mask when the caller has them (rows aligned)."""
    x, ok, _, _ = _solve_pairs_trig(dets, model, anchor, d1, d2, k1, k2, xm, ls, xd_ok)
    return x, ok


def _solve_pairs_trig(
    dets: Detections, model: WallModel, anchor: FloatArray, d1: IntArray, d2: IntArray,
    k1: IntArray, k2: IntArray, xm: FloatArray, ls: float,
    xd_ok: tuple[FloatArray, BoolArray] | None = None,
) -> tuple[FloatArray, BoolArray, FloatArray, FloatArray]:
    """`_solve_pairs`, also returning cos and sin of the (2Q,) yaws."""
    psi1 = sg.line_angle_diff(model.angle[k1], dets.angle[d1])
    psi2 = sg.line_angle_diff(model.angle[k2], dets.angle[d2])
    yaw = psi1 + sg.line_angle_diff(psi2, psi1) / 2.0
    if xd_ok is None:
        xd, ok = sg.line_intersections(dets.a[d1], dets.dir[d1], dets.a[d2], dets.dir[d2])
    else:
        xd, ok = xd_ok
    s = math.exp(ls)
    n = yaw.shape[0]
    out = np.empty((2 * n, 4))
    cos_y, sin_y = np.empty(2 * n), np.empty(2 * n)
    rx, ry = xd[:, 0] - anchor[0], xd[:, 1] - anchor[1]
    for i, flip in enumerate((0.0, math.pi)):
        y = np.asarray(wrap_angle(yaw + flip), dtype=np.float64)
        c, sn = np.cos(y), np.sin(y)
        o = out[i * n:(i + 1) * n]
        o[:, 0] = xm[:, 0] - s * (c * rx - sn * ry)
        o[:, 1] = xm[:, 1] - s * (sn * rx + c * ry)
        o[:, 2] = y
        o[:, 3] = ls
        cos_y[i * n:(i + 1) * n], sin_y[i * n:(i + 1) * n] = c, sn
    return out, np.concatenate([ok, ok]), cos_y, sin_y


def _pair_overlap_ok(
    x: FloatArray, dets: Detections, model: WallModel, cfg: MatchConfig, anchor: FloatArray,
    d1: IntArray, d2: IntArray, k1: IntArray, k2: IntArray,
    trig: tuple[FloatArray, FloatArray] | None = None, flips: bool = False,
) -> BoolArray:
    """Both detections of a pair, under its own hypothesis, overlap their model segments
    (the interval test that rejects the 180-degree flip and the far ends of long walls):
    `segments.overlap_fractions` of each transformed detection against its model segment,
    with the segments' constants taken from the model (`WallModel.seg_t`).

    `trig`: cos and sin of x[:, 2] when the caller has them. `flips`: x holds the Q rows of
    `d1, d2, k1, k2` twice (both yaw solutions, as `_solve_pairs` returns them), so the
    detections' and segments' constants are gathered once for both."""
    s = np.exp(x[:, 3])
    c, sn = (np.cos(x[:, 2]), np.sin(x[:, 2])) if trig is None else trig
    tol = cfg.extent_tol_m + cfg.pair_spacing_tol_m
    ra, rb = dets.a - anchor, dets.b - anchor
    shape = (2, -1) if flips else (-1,)
    s, c, sn, x0, x1 = (v.reshape(shape) for v in (s, c, sn, x[:, 0], x[:, 1]))
    ok = np.ones(s.shape, dtype=bool)
    for d, k in ((d1, k1), (d2, k2)):
        ax, ay, ux, uy, length = model.seg_t[:, k]
        t = []
        for rel in (ra, rb):
            rx, ry = rel[d, 0], rel[d, 1]
            px = s * (c * rx - sn * ry) + x0
            py = s * (sn * rx + c * ry) + x1
            t.append((px - ax) * ux + (py - ay) * uy)
        lo, hi = np.minimum(t[0], t[1]), np.maximum(t[0], t[1])
        inside = np.minimum(hi, length + tol) - np.maximum(lo, -tol)
        ok &= np.maximum(inside, 0.0) / np.maximum(hi - lo, 1e-6) >= cfg.min_overlap
    return ok.reshape(-1)


def global_hypotheses(
    dets: Detections, model: WallModel, cfg: MatchConfig, anchor: FloatArray,
    rng: np.random.Generator, ls: float = 0.0,
) -> FloatArray:
    """Steps 1-3 over the whole map: (H, 4) hypotheses from the pair table."""
    di, dj = _det_pairs(dets, cfg, rng)
    if di.size == 0:
        return np.zeros((0, 4))
    delta = np.mod(dets.angle[dj] - dets.angle[di], math.pi)
    spacing = sg.segment_distances(dets.segs[di], dets.segs[dj])
    rows, qq = model.lookup_pairs_many(delta, spacing, cfg.pair_angle_tol_rad,
                                       cfg.pair_spacing_tol_m)
    if rows.size == 0:
        return np.zeros((0, 4))
    cap = 8 * cfg.max_hypotheses
    if rows.size > cap:  # keep the work bounded on huge maps: a random subset
        pick = np.sort(rng.choice(rows.size, size=cap, replace=False))
        rows, qq = rows[pick], qq[pick]
    d1, d2 = di[qq], dj[qq]
    k1, k2 = model.pair_i[rows], model.pair_j[rows]
    # the detected lines' intersection, once per detected pair
    xd, ok_d = sg.line_intersections(dets.a[di], dets.dir[di], dets.a[dj], dets.dir[dj])
    x, ok, cos_y, sin_y = _solve_pairs_trig(dets, model, anchor, d1, d2, k1, k2,
                                            model.pair_x[rows], ls, (xd[qq], ok_d[qq]))
    ok &= _pair_overlap_ok(x, dets, model, cfg, anchor, d1, d2, k1, k2, (cos_y, sin_y),
                           flips=True)
    return x[ok]


def window_candidates(
    dets: Detections, model: WallModel, cfg: MatchConfig, anchor: FloatArray, prior: Prior,
) -> IntArray:
    """Model segments each detection can reach under the prior: (M, K) indices (-1 pad).

    The window widens with the prior's uncertainty: a detection at distance r from the
    anchor may be off by sqrt(sigma_xy^2 + (r sigma_yaw)^2), so it is compared with the
    model segments near the prior's map position within working radius + window, with
    distance tolerance tol_d + k sigma and angle tolerance tol_a + k sigma_yaw (capped)."""
    p = prior.cov
    sig_xy = math.sqrt(max(float(np.linalg.eigvalsh(p[:2, :2]).max()), 0.0))
    sig_yaw = math.sqrt(max(float(p[2, 2]), 0.0))
    near = model.near(prior.x[:2], cfg.working_radius_m + cfg.window_max_m)
    if near.size == 0:
        return np.full((dets.m, 1), -1, dtype=np.int64)
    xp = prior.x[None, :]
    x1, y1, x2, y2 = _transform_ends(xp, anchor, dets.a, dets.b)
    r = np.hypot(dets.mid[:, 0] - anchor[0], dets.mid[:, 1] - anchor[1]) + 0.5 * dets.length
    win = np.minimum(cfg.inlier_dist_tol_m + cfg.window_sigmas * np.hypot(sig_xy, r * sig_yaw),
                     cfg.window_max_m)
    a_tol = min(cfg.inlier_angle_tol_rad + cfg.window_sigmas * sig_yaw, cfg.window_max_yaw_rad)
    q, d = _quality(model, cfg, x1[0][:, None], y1[0][:, None], x2[0][:, None],
                    y2[0][:, None], near[None, :], dist_tol_m=float(win.max()),
                    angle_tol_rad=a_tol, extent_tol_m=cfg.extent_tol_m + float(win.max()))
    q = np.where(d < win[:, None], q, 0.0)
    kc = min(cfg.max_candidates, int(near.size))
    order = np.argsort(-q, axis=1)[:, :kc]
    top_q = np.take_along_axis(q, order, axis=1)
    return np.where(top_q > 0.0, near[order], -1).astype(np.int64)


def local_hypotheses(
    dets: Detections, model: WallModel, cfg: MatchConfig, anchor: FloatArray, prior: Prior,
    cand: IntArray, rng: np.random.Generator,
) -> FloatArray:
    """Steps 1-3 restricted by the prior: pairs of window candidates; of the two yaw
    solutions the one nearer the prior's yaw is kept."""
    di, dj = _det_pairs(dets, cfg, rng)
    if di.size == 0:
        return np.zeros((0, 4))
    kc = cand.shape[1]
    c1 = np.repeat(cand[di], kc, axis=1).reshape(-1)  # (Q * kc * kc,)
    c2 = np.tile(cand[dj], (1, kc)).reshape(-1)
    q = np.repeat(np.arange(di.size), kc * kc)
    ok = (c1 >= 0) & (c2 >= 0) & (c1 != c2)
    c1, c2, q = c1[ok], c2[ok], q[ok]
    if q.size == 0:
        return np.zeros((0, 4))
    d1, d2 = di[q], dj[q]
    # the angle differences must match: |wrap_pi((phi2 - phi1) - (theta2 - theta1))| <= tol
    dd = sg.line_angle_diff(model.angle[c2] - model.angle[c1], dets.angle[d2] - dets.angle[d1])
    ok = np.abs(dd) <= cfg.pair_angle_tol_rad
    d1, d2, c1, c2 = d1[ok], d2[ok], c1[ok], c2[ok]
    if d1.size == 0:
        return np.zeros((0, 4))
    xm, ok_m = sg.line_intersections(model.a[c1], model.dir[c1], model.a[c2], model.dir[c2])
    x, ok = _solve_pairs(dets, model, anchor, d1, d2, c1, c2, xm, float(prior.x[3]))
    ok &= np.concatenate([ok_m, ok_m])
    n = d1.size
    dyaw = np.abs(np.asarray(wrap_angle(x[:, 2] - prior.x[2]), dtype=np.float64))
    near_flip = np.where(dyaw[:n] <= dyaw[n:], 0, 1)  # per row: the flip nearer the prior
    sel = np.arange(n) + n * near_flip
    return x[sel][ok[sel]]


def cluster(x: FloatArray, cfg: MatchConfig) -> tuple[FloatArray, IntArray]:
    """Hypotheses binned on a (cluster_xy, cluster_xy, cluster_yaw) grid of the anchor pose;
    one representative per occupied cell and the number of hypotheses in it (its votes)."""
    if x.shape[0] == 0:
        return x, np.zeros(0, dtype=np.int64)
    ix = np.floor(x[:, 0] / cfg.cluster_xy_m).astype(np.int64)
    iy = np.floor(x[:, 1] / cfg.cluster_xy_m).astype(np.int64)
    yaw = np.asarray(wrap_angle(x[:, 2]), dtype=np.float64)
    iz = np.floor((yaw + math.pi) / cfg.cluster_yaw_rad).astype(np.int64)
    key = ((ix + (1 << 20)) << 42) | ((iy + (1 << 20)) << 21) | (iz & ((1 << 21) - 1))
    _, first, votes = np.unique(key, return_index=True, return_counts=True)
    return x[first], votes.astype(np.int64)


# --------------------------------------------------------------------------- refinement
def _lever_scaling(cfg: MatchConfig) -> FloatArray:
    """D = diag(1, 1, L, L): yaw and ln-scale expressed as displacements at lever L, so that
    eigenvalues of the information can be compared with one threshold in metres."""
    return np.array([1.0, 1.0, cfg.lever_m, cfg.lever_m])[: cfg.dof]


def refine(
    x0: FloatArray, dets: Detections, model: WallModel, cfg: MatchConfig, anchor: FloatArray,
    cand: IntArray, prior: Prior | None = None, votes: int = 0, iterations: int | None = None,
    reassociate: bool = True,
) -> Candidate | None:
    """Robust Gauss-Newton on all inliers, re-associating each detection with its best
    candidate segment at every iteration (`cand`: (M, K) model indices).

    Residuals: each inlier's two endpoints against its model line, r = n . T(p) - c, with
    v = e^ls R(yaw) (p - a):  dr/dc = n, dr/dyaw = n . (J v) = n_y v_x - n_x v_y,
    dr/dls = n . v; plus the one-sided extent residuals (`_extent_residuals`). Weights
    w = huber(r / sigma) / sigma^2 (sigma: the detection's noise). Normal equations
    A = J^T W J / kappa, g = J^T W r / kappa, kappa = max(1, chi2 / (n - dof)) the reduced
    chi-square, so the covariance follows the residuals; step dx = -A^-1 g.

    Directions in which A is weaker than 1 / null_sigma^2 (in lever-scaled units) are left
    to the prior: its information is added only in that null space and the detections'
    weak information there is dropped, so information already in the prior is never
    counted twice (the prior came from earlier matches of mostly the same planes). Without
    a prior they stay unconstrained (flagged by `null_dims`)."""
    return refine_many(np.asarray(x0, dtype=np.float64).reshape(1, 4), dets, model, cfg,
                       anchor, [cand], prior, [votes], iterations, reassociate)[0]


def refine_many(
    x0s: FloatArray, dets: Detections, model: WallModel, cfg: MatchConfig, anchor: FloatArray,
    cands: list[IntArray], prior: Prior | None = None, votes: list[int] | None = None,
    iterations: int | None = None, reassociate: bool = True,
) -> list[Candidate | None]:
    """`refine` of several hypotheses x0s (C, 4) of the same detections, each with its own
    candidates `cands[c]` (M, K_c), in lock step: the association, the residuals and the
    weights of all of them are computed together (one pass of numpy calls instead of one
    per hypothesis), the normal equations, their eigen-split and the step of each on its
    own. Each hypothesis stops iterating when it would alone, and its result is the one it
    gets alone, to the bit (the same operations on the same numbers, in the same order)."""
    f = cfg.dof
    dsc = _lever_scaling(cfg)
    outer = np.outer(dsc, dsc)
    nc = int(x0s.shape[0])
    xs = [np.array(x0s[c], dtype=np.float64).copy() for c in range(nc)]
    if not cfg.similarity:
        for x in xs:
            x[3] = 0.0
    votes = [0] * nc if votes is None else votes
    prior_sc = None
    if prior is not None:
        try:
            prior_sc = np.linalg.inv(prior.cov[:f, :f]) / outer  # lever-scaled information
        except np.linalg.LinAlgError:
            prior_sc = None
    scale_info = 1.0 / cfg.scale_prior_sigma**2 if cfg.similarity and prior is None else 0.0
    null_thr = 1.0 / cfg.null_sigma_m**2
    # the candidates of all hypotheses, padded to one width with -1 (a missing candidate
    # scores 0, so the best one is unchanged); only the valid ones (often less than half:
    # the k-nearest lists are padded with -1) are evaluated, q = 0 elsewhere as
    # `_quality_rows` gives, with their model rows gathered once (one contiguous array per
    # quantity)
    m = dets.m
    kc = max([1] + [int(c.shape[1]) for c in cands])
    if nc == 1 and cands[0].shape[1] == kc:
        cand_flat = np.ascontiguousarray(cands[0], dtype=np.int64).reshape(-1)
    else:
        cand3 = np.full((nc, m, kc), -1, dtype=np.int64)
        for c, cd in enumerate(cands):
            cand3[c, :, :cd.shape[1]] = cd
        cand_flat = cand3.reshape(-1)
    e_sel = np.flatnonzero(cand_flat >= 0)
    e_hm = e_sel // kc
    e_cl, e_row = e_hm // m, e_hm % m
    hm_base = np.arange(nc * m) * kc
    pc = model.pack_t[:, cand_flat[e_sel]]
    tol_d, sin_tol, ext = _tolerances(cfg)
    length_ext = pc[6] + ext
    ra = dets.a - anchor
    rb = dets.b - anchor
    rax, ray, rbx, rby = ra[:, 0], ra[:, 1], rb[:, 0], rb[:, 1]
    eax, eay, ebx, eby = rax[e_row], ray[e_row], rbx[e_row], rby[e_row]
    # all 2M endpoints (first ends, then second ends) relative to the anchor, their noise
    relx, rely = np.concatenate([rax, rbx]), np.concatenate([ray, rby])
    sig_all = np.concatenate([dets.sigma_m, dets.sigma_m])

    def rotations(cl: list[int]) -> list[tuple[float, float, float, float, float]]:
        """Per hypothesis of `cl`: s, cos yaw, sin yaw, c_x, c_y."""
        return [(math.exp(xs[c][3]), math.cos(xs[c][2]), math.sin(xs[c][2]), float(xs[c][0]),
                 float(xs[c][1])) for c in cl]

    def associate() -> tuple[IntArray, FloatArray]:
        """(C, M) best segment (-1: outlier) and its quality of every detection under each
        hypothesis."""
        rot = [(s_ * c_, s_ * sn_, x0_, x1_) for s_, c_, sn_, x0_, x1_ in rotations(
            list(range(nc)))]
        coef: list[FloatArray | float] = (list(rot[0]) if nc == 1 else
                                          [np.array(v)[e_cl] for v in zip(*rot)])
        ce, se, x0e, x1e = coef
        qf = np.zeros(nc * m * kc)
        qf[e_sel] = _quality_rows(pc, None, ce * eax - se * eay + x0e, se * eax + ce * eay + x1e,
                                  ce * ebx - se * eby + x0e, se * ebx + ce * eby + x1e, tol_d,
                                  sin_tol, ext, cfg.min_overlap, length_ext)[0]
        best = np.argmax(qf.reshape(nc * m, kc), axis=1) + hm_base  # flat index of the best
        qb = qf[best].reshape(nc, m)
        return np.where(qb > 0.0, cand_flat[best].reshape(nc, m), -1), qb

    assoc, qual = associate()
    a_s = [np.zeros((f, f))] * nc
    a_tot = [np.eye(f)] * nc
    a_cov = [np.zeros((f, f))] * nc
    null_dims = [f] * nc
    chi2_red = [1.0] * nc
    last_rows: list[Any] = [None] * nc  # each hypothesis' rows at its last step
    failed = [False] * nc
    active = list(range(nc))
    for _ in range(cfg.refine_iterations if iterations is None else iterations):
        n_all = (assoc >= 0).sum(axis=1)
        for c in active:
            if n_all[c] < 2:
                failed[c] = True
        active = [c for c in active if not failed[c]]
        if not active:
            break
        res = _residuals_many(active, assoc, rotations(active), relx, rely, sig_all, model,
                              cfg)
        small_l = []
        for a, c in enumerate(active):
            r, jac, w, wrr, in_cov, _, _ = res[a]
            last_rows[c] = res[a]
            x = xs[c]
            chi2_red[c] = float(np.sum(wrr)) / max(1, r.size - f)
            kappa = max(1.0, chi2_red[c])
            jw = jac.T * (w / kappa)
            a_sc = (jw @ jac) / outer  # lever-scaled A
            g_sc = (jw @ r) / dsc
            # the information the covariance keeps: a one-sided extent bound (a detection
            # whose end reaches its wall's end) holds the estimate, but only on one side;
            # counted as a measurement it would claim a certainty it does not give (a short
            # detection in a long niche can slide until its end stops it). Only a detection
            # bounded at both ends (spanning its wall) informs the covariance along it.
            a_cov[c] = (jw[:, in_cov] @ jac[in_cov]) / outer
            if scale_info:
                a_sc[3, 3] += scale_info / outer[3, 3]
                a_cov[c][3, 3] += scale_info / outer[3, 3]
                g_sc[3] += scale_info * x[3] / dsc[3]
            # eigen-split into constrained / unconstrained directions
            vec, strong, a_s[c], pi_n, a_tot[c] = _split_information(a_sc, prior_sc, null_thr)
            null_dims[c] = f - int(np.count_nonzero(strong))
            vs = vec[:, strong]
            rhs = vs @ (vs.T @ g_sc)
            if pi_n is not None and prior is not None:
                dxp = (x - prior.x)[:f].copy()
                dxp[2] = float(wrap_angle(float(dxp[2])))
                rhs = rhs + pi_n @ (dxp * dsc)
            step = np.linalg.solve(a_tot[c], rhs) / dsc
            x[:f] -= step
            x[2] = float(wrap_angle(float(x[2])))
            small_l.append(all(abs(v) < 1e-4 for v in (step * dsc).tolist()))
        if not reassociate:  # the association stays; only the final one is recomputed
            active = [c for c, small in zip(active, small_l) if not small]
            continue
        new_assoc, new_qual = associate()
        still = []
        for c, small in zip(active, small_l):
            converged = small and bool(np.array_equal(new_assoc[c], assoc[c]))
            assoc[c], qual[c] = new_assoc[c], new_qual[c]
            if not converged:
                still.append(c)
        active = still
    if not reassociate:
        assoc, qual = associate()
    inv_d = np.diag(1.0 / dsc)
    fresh = dets.weight >= FRESH_WEIGHT
    out: list[Candidate | None] = []
    for c in range(nc):
        inl_mask = assoc[c] >= 0
        n_inl = int(np.count_nonzero(inl_mask))
        if failed[c] or n_inl < 2:
            out.append(None)
            continue
        cov = np.zeros((4, 4))
        cov_b = np.zeros((4, 4))
        cov[:f, :f] = inv_d @ np.linalg.inv(a_tot[c]) @ inv_d
        lam, vec = np.linalg.eigh(a_s[c])
        lam_b = np.where(lam >= null_thr, lam, 1.0 / UNCONSTRAINED_VAR)
        cov_b[:f, :f] = inv_d @ ((vec / lam_b) @ vec.T) @ inv_d
        if not cfg.similarity:
            cov[3, 3] = cov_b[3, 3] = 1e-12
        # the published covariance: computed when asked for (a fix; most candidates of a
        # global search are never published)
        fix_args = (a_cov[c], prior_sc, null_thr, last_rows[c], chi2_red[c], dsc,
                    dets.drift_m, inv_d, cfg.similarity, dets.drift_scale)
        out.append(Candidate(xs[c], cov, cov_b, n_inl, float((qual[c] * dets.weight).sum()),
                             assoc[c].copy(), float(dets.weight[inl_mask].sum()), null_dims[c],
                             float(chi2_red[c]), int(votes[c]), int(fresh.sum()),
                             int((fresh & inl_mask).sum()), fix_args))
    return out


def _published_cov_sc(
    a_cov: FloatArray, prior_sc: FloatArray | None, null_thr: float, rows: Any,
    chi2_red: float, dsc: FloatArray, drift_m: FloatArray, drift_scale: float = 1.0,
) -> FloatArray:
    """The lever-scaled covariance a fix publishes. Without drift, inv(A_post) of the
    information the covariance keeps (`a_cov`, split as in the step). A plane's sigma is
    hypot(noise, d_i), d_i = drift rate x metres walked since it was registered: the drift
    part moves all planes together (one drift vector u, scaled by each plane's age), so it
    does not average out over planes as independent noise does. The estimate's response to
    the rows' errors, dx = A^-1 P_s J' W e (P_s: the directions the planes constrain), gives
    the sandwich: cov = B diag(W^2 kappa (sigma^2 - d^2)) B' + M M' + the null space's
    part, B = A^-1 P_s J', M = B diag(W sqrt(kappa) d) J_c (J_c: a row's response to a
    translation of its plane, its Jacobian's first two columns), kappa the reduced
    chi-square (W already holds 1 / kappa). With d = 0 it is inv(A_post) again.

    The weights W are the estimate's own (sigma from the configured drift rate), but the
    drift the planes really share is `drift_scale` x d (the rate measured from the accepted
    transforms, `drift_rate.py`, over the configured one): the sandwich counts the error an
    estimate with these weights really has, M = B diag(W sqrt(kappa) drift_scale d) J_c,
    while the independent part keeps sigma^2 - d^2, the plane noise."""
    vec, strong, a_s, _, a_post = _split_information(a_cov, prior_sc, null_thr)
    ainv = np.asarray(np.linalg.inv(a_post), dtype=np.float64)
    if rows is None or not strong.any() or not np.any(drift_m > 0.0):
        return ainv
    _, jac, w, _, in_cov, sig, row_det = rows
    kappa = max(1.0, chi2_red)
    j_in = jac[in_cov]
    wk = w[in_cov] / kappa
    sig_in = sig[in_cov]
    d = drift_m[row_det[in_cov]]
    vs = vec[:, strong]
    lam, vs_e = np.linalg.eigh(a_s)  # A_s's eigen-decomposition on its own subspace
    keep = lam >= null_thr
    a_s_inv = (vs_e[:, keep] / lam[keep]) @ vs_e[:, keep].T
    b = a_s_inv @ (vs @ vs.T) @ (j_in / dsc).T  # (f, R) lever-scaled response
    indep = (b * (wk**2 * kappa * np.maximum(sig_in**2 - d**2, 0.0))) @ b.T
    m = (b * (wk * math.sqrt(kappa) * max(float(drift_scale), 0.0) * d)) @ j_in[:, 0:2]
    null_part = ainv - a_s_inv  # A_post is block-diagonal in the strong / null split
    return indep + m @ m.T + null_part


def _split_information(
    a: FloatArray, prior_sc: FloatArray | None, null_thr: float
) -> tuple[FloatArray, BoolArray, FloatArray, FloatArray | None, FloatArray]:
    """Eigen-split of the lever-scaled information `a`: (eigenvectors, the mask of the
    directions stronger than `null_thr`, A_s = the information in those, the prior's
    information in the null space P_n Lambda_prior P_n (None without a prior or null
    space), A_tot = A_s + that + P_n / UNCONSTRAINED_VAR)."""
    lam, vec = np.linalg.eigh(a)
    strong = lam >= null_thr
    vs = vec[:, strong]
    a_s = (vs * lam[strong]) @ vs.T
    a_tot = a_s.copy()
    pi_n = None
    if not strong.all():
        vn = vec[:, ~strong]
        pn = vn @ vn.T
        if prior_sc is not None:
            pi_n = pn @ prior_sc @ pn
            a_tot += pi_n
        a_tot += pn / UNCONSTRAINED_VAR
    return vec, strong, a_s, pi_n, a_tot


def _residuals_many(
    active: list[int], assoc: IntArray, rot: list[tuple[float, float, float, float, float]],
    relx: FloatArray, rely: FloatArray, sig_all: FloatArray, model: WallModel,
    cfg: MatchConfig,
) -> list[tuple[FloatArray, FloatArray, FloatArray, FloatArray, BoolArray, FloatArray,
                IntArray]]:
    """The Gauss-Newton rows of the hypotheses `active` (their associations `assoc[c]`,
    rotations `rot` = (s, cos, sin, c_x, c_y) per hypothesis), computed together. Per
    hypothesis (r, J, w, w r^2, kept in the covariance, sigma, detection), its rows in
    `refine`'s order: its n inliers' first endpoints, their second endpoints against their
    model lines, then the extent residuals (`_extent_residuals`) of the lower ends, then of
    the upper ends. J is C-contiguous, or the first columns of an (N, 4) array when there is
    no extent residual (the layouts `refine` had)."""
    f = cfg.dof
    m = assoc.shape[1]
    na = len(active)
    if na == 1:
        det = np.flatnonzero(assoc[active[0]] >= 0)
        seg = assoc[active[0]][det]
    else:
        cl, det = np.nonzero(assoc[active] >= 0)  # the inliers, hypothesis after hypothesis
        seg = assoc[active][cl, det]
    n1 = det.size
    # work layout: the n1 first endpoints, then the n1 second endpoints
    ends = np.concatenate([det, det + m])
    rows = model.pack_t[:, np.concatenate([seg, seg])]
    if na == 1:
        s, c, sn, x0, x1 = rot[0]
        vx, vy, px, py = _endpoints(relx[ends], rely[ends], s, c, sn, x0, x1)
    else:
        clw = np.concatenate([cl, cl])
        rot_a = [np.array(v)[clw] for v in zip(*rot)]
        vx, vy, px, py = _endpoints(relx[ends], rely[ends], *rot_a)
    r_line = rows[0] * px + rows[1] * py - rows[2]
    sig_w = sig_all[ends]
    if cfg.extent_constraints:
        e_rows, r_e, two_sided, n_lo = _extent_residuals(px, py, rows, n1, cfg)
    else:
        e_rows, r_e, two_sided = np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0, bool)
        n_lo = 0
    # a line row's Jacobian has the normal n, an extent row's the direction u of the row
    # of its endpoint
    if na == 1:  # the rows are in refine's order already
        nt = 2 * n1 + int(e_rows.size)
        first, tot, n_ext = [0], [nt], [int(e_rows.size)]
        r = np.concatenate([r_line, r_e])
        ax = np.concatenate([rows[0], rows[3, e_rows]])
        ay = np.concatenate([rows[1], rows[4, e_rows]])
        vxa, vya = np.concatenate([vx, vx[e_rows]]), np.concatenate([vy, vy[e_rows]])
        sig = np.concatenate([sig_w, np.hypot(cfg.extent_noise_m, sig_w[e_rows])])
        in_cov = np.concatenate([np.ones(2 * n1, dtype=bool), two_sided])
        row_det = np.concatenate([det, det, np.concatenate([det, det])[e_rows]])
    else:  # each row to its place in its hypothesis' rows
        n_c = np.bincount(cl, minlength=na)
        pos = np.arange(n1) - (np.cumsum(n_c) - n_c)[cl]  # rank of an inlier in its hypothesis
        lo_cl, hi_cl = clw[e_rows[:n_lo]], clw[e_rows[n_lo:]]
        nlo_c = np.bincount(lo_cl, minlength=na)
        nhi_c = np.bincount(hi_cl, minlength=na)
        tot_a = 2 * n_c + nlo_c + nhi_c
        first_a = np.cumsum(tot_a) - tot_a
        dst_line = np.concatenate([first_a[cl] + pos, first_a[cl] + n_c[cl] + pos])
        lo_rank = np.arange(lo_cl.size) - (np.cumsum(nlo_c) - nlo_c)[lo_cl]
        hi_rank = np.arange(hi_cl.size) - (np.cumsum(nhi_c) - nhi_c)[hi_cl]
        dst_ext = np.concatenate([first_a[lo_cl] + 2 * n_c[lo_cl] + lo_rank,
                                  first_a[hi_cl] + 2 * n_c[hi_cl] + nlo_c[hi_cl] + hi_rank])
        nt = int(tot_a.sum())
        first, tot, n_ext = first_a.tolist(), tot_a.tolist(), (nlo_c + nhi_c).tolist()
        src = np.empty(nt, dtype=np.int64)  # the endpoint (work row) of every row
        src[dst_line] = np.arange(2 * n1)
        src[dst_ext] = e_rows
        r = np.empty(nt)
        r[dst_line] = r_line
        r[dst_ext] = r_e
        is_ext = np.zeros(nt, dtype=bool)
        is_ext[dst_ext] = True
        in_cov = np.ones(nt, dtype=bool)
        in_cov[dst_ext] = two_sided
        ax = np.where(is_ext, rows[3, src], rows[0, src])
        ay = np.where(is_ext, rows[4, src], rows[1, src])
        vxa, vya = vx[src], vy[src]
        sig_l = sig_w[src]
        sig = np.where(is_ext, np.hypot(cfg.extent_noise_m, sig_l), sig_l)
        row_det = np.concatenate([det, det])[src]
    jac = np.empty((nt, f))
    jac[:, 0] = ax
    jac[:, 1] = ay
    jac[:, 2] = ay * vxa - ax * vya
    if f > 3:
        jac[:, 3] = ax * vxa + ay * vya
    z = np.abs(r) / sig
    w = np.where(z <= cfg.huber_k, 1.0, cfg.huber_k / np.maximum(z, 1e-12)) / sig**2
    wrr = w * r * r
    if na == 1 and n_ext[0]:
        return [(r, jac, w, wrr, in_cov, sig, row_det)]
    out = []
    for a in range(na):
        sl = slice(first[a], first[a] + tot[a])
        j_a = jac[sl]
        if n_ext[a] == 0:
            buf = np.empty((tot[a], 4))
            buf[:, :f] = j_a
            j_a = buf[:, :f]
        out.append((r[sl], j_a, w[sl], wrr[sl], in_cov[sl], sig[sl], row_det[sl]))
    return out


def _endpoints(
    rx: FloatArray, ry: FloatArray, s: FloatArray | float, c: FloatArray | float,
    sn: FloatArray | float, x0: FloatArray | float, x1: FloatArray | float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """v = e^ls R(yaw) (p - a) of endpoints relative to the anchor, and T(p) = v + c."""
    vx, vy = s * (c * rx - sn * ry), s * (sn * rx + c * ry)
    return vx, vy, vx + x0, vy + x1


def _extent_residuals(
    px: FloatArray, py: FloatArray, rows: FloatArray, n: int, cfg: MatchConfig,
) -> tuple[IntArray, FloatArray, BoolArray, int]:
    """One-sided extent residuals: a detection lies within its wall's chain. With
    t_i = u . T(p_i) - (u . a + chain_lo) the endpoints' positions along the chain of
    length L_c, the residuals are min(0, min t_i) and max(0, max t_i - L_c), kept where an
    end is beyond its bound or within extent_noise of it (left out deeper inside);
    dt/dc = u, dt/dyaw = u . (J v) = u_y v_x - u_x v_y, dt/dls = u . v.
    Sigma: hypot(extent_noise, the detection's sigma).
    `px, py` hold the transformed endpoints T(p), the n first endpoints, then the n second
    endpoints; `rows` their model rows (`WallModel.pack_t` gathered, quantities first).
    Returns the endpoint row of each residual (its Jacobian row is that of the line
    residual with u for n), the residuals (the lower ends', then the upper ends'), a mask
    of the rows of detections bounded at both ends (they span their chain) and the number
    of lower-end residuals."""
    ux, uy, s0, lc = rows[3], rows[4], rows[5], rows[6]
    t = ux * px + uy * py - s0
    t1, t2 = t[:n], t[n:]
    first_lo = t1 <= t2
    ar = np.arange(n)
    lo_i = np.where(first_lo, ar, ar + n)  # row of the lower endpoint
    hi_i = np.where(first_lo, ar + n, ar)
    # active set: beyond the bound, or within extent_noise of it (residual 0 there, but its
    # information counts: a detection that reaches its wall's end pins the position along)
    e_lo, e_hi = t[lo_i], t[hi_i] - lc[hi_i]
    act_lo, act_hi = e_lo < cfg.extent_noise_m, e_hi > -cfg.extent_noise_m
    ends = np.concatenate([lo_i[act_lo], hi_i[act_hi]])
    r = np.concatenate([np.minimum(e_lo[act_lo], 0.0), np.maximum(e_hi[act_hi], 0.0)])
    both = act_lo & act_hi
    return ends, r, np.concatenate([both[act_lo], both[act_hi]]), int(np.count_nonzero(act_lo))


# --------------------------------------------------------------------------- one match
def match(
    dets: Detections, model: WallModel, cfg: MatchConfig, anchor: FloatArray,
    prior: Prior | None = None, rng: np.random.Generator | None = None, fast: bool = False,
    extra: FloatArray | None = None,
    favoured: Callable[[FloatArray], BoolArray] | None = None,
) -> MatchResult:
    """One match of `dets` (in odom, anchored at the device position `anchor`) against
    `model`: a local search restricted by `prior` when given, otherwise a global search.
    Returns the refined candidates, best first (most support, then quality), distinct.

    `fast` (with a prior): no hypotheses, the prior itself is refined against the model
    segments nearest to each detection under it (the tracking fast path; the caller runs
    the full local search regularly and whenever the fast result degrades). `extra` (H, 4)
    are hypotheses added to a global search (the previous update's candidates, so that a
    rival seen once is not lost to the random draw of pairs). `favoured` (global search):
    which cluster representatives (H, 4) an outside prior finds plausible; after the usual
    `refine_top_global` refinements, as many more are spent on the best favoured clusters
    not yet covered (only added: in a symmetric building the twins the prior will rule
    out would otherwise take half the refinements, and the right hypothesis may be left
    out of the search)."""
    rng = rng if rng is not None else np.random.default_rng(0)
    anchor = np.asarray(anchor, dtype=np.float64).reshape(2)
    if dets.m < 2:
        return MatchResult("none", ())
    if fast and prior is not None:
        cand0 = _merge_candidates(np.zeros((dets.m, 0), dtype=np.int64), dets, model, cfg,
                                  anchor, prior.x, midpoint=True, knn=cfg.fast_knn)
        cnd = refine(prior.x, dets, model, cfg, anchor, cand0, prior,
                     iterations=cfg.fast_iterations, reassociate=False)
        return MatchResult("fast", (cnd,) if cnd is not None else (), 1, 1)
    if prior is not None:
        mode = "local"
        cand_shared = window_candidates(dets, model, cfg, anchor, prior)
        hyps = local_hypotheses(dets, model, cfg, anchor, prior, cand_shared, rng)
        hyps = np.vstack([prior.x[None, :], hyps])
    else:
        mode = "global"
        hyps = global_hypotheses(dets, model, cfg, anchor, rng)
    n_hyp = int(hyps.shape[0])
    reps, votes = cluster(hyps, cfg)
    if extra is not None and extra.shape[0] and mode == "global":
        # carried-over hypotheses: as many votes as the best cluster, so they are kept
        reps = np.vstack([extra, reps])
        votes = np.concatenate([np.full(extra.shape[0], int(votes.max()) if votes.size else 1),
                                votes])
    if reps.shape[0] == 0:
        return MatchResult(mode, (), n_hyp, 0)
    if reps.shape[0] > cfg.max_hypotheses:  # the most voted-for clusters
        keep = np.argsort(-votes, kind="stable")[: cfg.max_hypotheses]
        reps, votes = reps[keep], votes[keep]
    if mode == "local":
        cand: IntArray = cand_shared
        count, qsum, _, _ = score(reps, dets, model, cfg, anchor, cand)
    elif reps.shape[0] > cfg.preempt_keep and dets.m > cfg.preempt_dets:
        # preemptive scoring: every cluster on the most informative detections first,
        # the best `preempt_keep` of them on all. A detection's candidates and best quality
        # under a hypothesis do not depend on the other detections, so the kept clusters'
        # ones on the first detections are those of the first pass: only the other
        # detections are looked up and scored again.
        w = dets.length / dets.sigma_m
        first = np.zeros(dets.m, dtype=bool)
        first[np.argsort(-w, kind="stable")[: cfg.preempt_dets]] = True
        sub, rest = np.flatnonzero(first), np.flatnonzero(~first)
        cand_sub = global_candidates(reps, dets, model, cfg, anchor, dets.mid[sub])
        qb_sub, _ = _best_rows(reps, dets.a[sub], dets.b[sub], model, cfg, anchor, cand_sub)
        count, qsum = _support(qb_sub, dets.weight[sub])
        keep = np.lexsort((-votes, -qsum, -count))[: cfg.preempt_keep]
        reps, votes = reps[keep], votes[keep]
        cand = np.empty((keep.size, dets.m, cand_sub.shape[2]), dtype=np.int64)
        cand[:, sub] = cand_sub[keep]
        cand[:, rest] = global_candidates(reps, dets, model, cfg, anchor, dets.mid[rest])
        qbest = np.empty((keep.size, dets.m))
        qbest[:, sub] = qb_sub[keep]
        qbest[:, rest] = _best_rows(reps, dets.a[rest], dets.b[rest], model, cfg, anchor,
                                    cand[:, rest])[0]
        count, qsum = _support(qbest, dets.weight)
    else:
        cand = global_candidates(reps, dets, model, cfg, anchor)
        count, qsum, _, _ = score(reps, dets, model, cfg, anchor, cand)
    order = np.lexsort((-votes, -qsum, -count))
    refined: list[Candidate] = []
    tried = 0
    top = cfg.refine_top if mode == "local" else cfg.refine_top_global
    # global: the first clusters are refined in one batch (`refine_many`): those this loop
    # will most likely refine (not covered by a cluster before them in the batch), refined
    # ahead; each result is that of its cluster alone, so the loop's decisions are
    # unchanged. Where the guess fails (refined candidates that cover clusters the batch
    # held: repetitive buildings), the loop goes on one cluster at a time, so it never
    # does much more work than without the batch.
    ahead: dict[int, Candidate | None] = {}
    for i_h, h in enumerate(order):
        if tried >= top or count[h] <= 0.0:
            break
        if mode == "local" and refined and qsum[h] < cfg.refine_min_ratio * refined[0].quality:
            break  # too weak to be a rival of the best even after refinement
        if any(not distinct(reps[h], c.x, cfg) for c in refined):
            continue  # a refined candidate already covers this cluster
        tried += 1
        if mode == "global":
            if int(h) not in ahead:
                size = top - tried + 1 if not ahead else 1  # h and the clusters after it
                batch: list[int] = []
                for g in order[i_h:]:
                    if len(batch) >= size or count[g] <= 0.0:
                        break
                    if int(g) in ahead or any(not distinct(reps[g], c.x, cfg) for c in refined) \
                            or any(not distinct(reps[g], reps[b], cfg) for b in batch):
                        continue
                    batch.append(int(g))
                # candidates near the refined pose, not only the hypothesis'
                c_b = _merge_candidates_many([cand[g] for g in batch], dets, model, cfg,
                                             anchor, reps[batch])
                ahead.update(zip(batch, refine_many(reps[batch], dets, model, cfg, anchor,
                                                    c_b, prior, [int(votes[g]) for g in batch])))
            cnd = ahead[int(h)]
        else:
            cnd = refine(reps[h], dets, model, cfg, anchor, cand if cand.ndim == 2 else cand[h],
                         prior, int(votes[h]))
        if cnd is None:
            continue
        if any(not distinct(cnd.x, c.x, cfg) for c in refined):
            continue
        refined.append(cnd)
    if favoured is not None and mode == "global":
        fav = np.asarray(favoured(reps), dtype=bool)
        more = 0
        for h in order:
            if more >= top:
                break
            if not fav[h] or count[h] <= 0.0 or int(h) in ahead:
                continue
            if any(not distinct(reps[h], c.x, cfg) for c in refined):
                continue
            more += 1
            c_h = _merge_candidates(cand[h], dets, model, cfg, anchor, reps[h])
            cnd = refine(reps[h], dets, model, cfg, anchor, c_h, prior, int(votes[h]))
            if cnd is not None and all(distinct(cnd.x, c.x, cfg) for c in refined):
                refined.append(cnd)
    refined.sort(key=lambda c: (-c.support, -c.quality))
    return MatchResult(mode, tuple(refined), n_hyp, int(reps.shape[0]))


def global_candidates(
    reps: FloatArray, dets: Detections, model: WallModel, cfg: MatchConfig, anchor: FloatArray,
    mid: FloatArray | None = None,
) -> IntArray:
    """(H, M, knn) candidate model segments of each detection under each hypothesis: the
    owners of the sample points nearest to its transformed midpoint (`mid`: the midpoints
    of some of the detections only, (M', 2); then (H, M', knn))."""
    mid = dets.mid if mid is None else mid
    x1, y1 = _transform_points(reps, anchor, mid)
    pts = np.stack([x1, y1], axis=2).reshape(-1, 2)
    reach = cfg.inlier_dist_tol_m + cfg.extent_tol_m
    return model.nearest(pts, cfg.knn, reach).reshape(reps.shape[0], mid.shape[0], -1)


def _merge_candidates(
    c_h: IntArray, dets: Detections, model: WallModel, cfg: MatchConfig, anchor: FloatArray,
    x: FloatArray, midpoint: bool = False, knn: int | None = None,
) -> IntArray:
    """Candidates for refining hypothesis `x`: `c_h` plus the k-nearest segments of points
    a quarter inwards from each detection's endpoints (a long detection's wall may be
    nearest there) and, with `midpoint`, of its midpoint; one (M, K) array."""
    return _merge_candidates_many([c_h], dets, model, cfg, anchor, x[None, :], midpoint,
                                  knn)[0]


def _merge_candidates_many(
    c_hs: list[IntArray], dets: Detections, model: WallModel, cfg: MatchConfig,
    anchor: FloatArray, xs: FloatArray, midpoint: bool = False, knn: int | None = None,
) -> list[IntArray]:
    """`_merge_candidates` of several hypotheses xs (H, 4) at once (one look-up)."""
    qp = dets.quarter_points(midpoint)
    xx, yy = _transform_points(xs, anchor, qp)
    reach = cfg.inlier_dist_tol_m + cfg.extent_tol_m
    near = model.nearest(np.stack([xx, yy], axis=2).reshape(-1, 2),
                         cfg.knn if knn is None else knn, reach)
    n_q, m = qp.shape[0], dets.m
    out = []
    for i, c_h in enumerate(c_hs):
        nh = near[i * n_q:(i + 1) * n_q]
        out.append(np.concatenate([c_h, *(nh[j * m:(j + 1) * m] for j in range(n_q // m))],
                                  axis=1))
    return out
