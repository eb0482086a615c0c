"""2D segment geometry on numpy arrays (ROS-free).

A segment array has shape (N, 4), rows (x1, y1, x2, y2) in metres. Segments are the floor
footprints of vertical planes, so they are undirected: a line angle is defined modulo pi
and every angle difference between lines is taken modulo pi.

Transforms are 2D similarities p' = s R(yaw) p + t (`Sim2`); rigid transforms are the
special case s = 1."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from indoorloc_core.geometry import wrap_angle

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

_EPS = 1e-12


def as_segments(a: object) -> FloatArray:
    """`a` as a C-contiguous float64 (N, 4) array (a (4,) row becomes (1, 4))."""
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.size == 4:
        arr = arr.reshape(1, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"segments must have shape (N, 4), got {arr.shape}")
    return arr


def lengths(segs: FloatArray) -> FloatArray:
    """Segment lengths (m): |b - a|."""
    return np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])


def midpoints(segs: FloatArray) -> FloatArray:
    """(N, 2) midpoints (a + b) / 2."""
    return 0.5 * (segs[:, 0:2] + segs[:, 2:4])


def directions(segs: FloatArray) -> FloatArray:
    """(N, 2) unit directions u = (b - a) / |b - a| (zero-length segments give (1, 0))."""
    d = segs[:, 2:4] - segs[:, 0:2]
    n = np.hypot(d[:, 0], d[:, 1])
    out = np.zeros_like(d)
    ok = n > _EPS
    out[ok] = d[ok] / n[ok, None]
    out[~ok, 0] = 1.0
    return out


def normals(dirs: FloatArray) -> FloatArray:
    """(N, 2) unit normals n = (-u_y, u_x) (u rotated by +90 deg)."""
    return np.stack([-dirs[:, 1], dirs[:, 0]], axis=1)


def line_angles(segs: FloatArray) -> FloatArray:
    """Undirected line angles in [0, pi): atan2(dy, dx) mod pi."""
    return np.mod(np.arctan2(segs[:, 3] - segs[:, 1], segs[:, 2] - segs[:, 0]), math.pi)


def line_angle_diff(a: FloatArray | float, b: FloatArray | float) -> FloatArray:
    """Signed difference a - b of undirected line angles, in [-pi/2, pi/2):
    wrap(2 (a - b)) / 2 (lines are the same modulo pi)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return np.asarray(wrap_angle(np.asarray(2.0 * d, dtype=np.float64)), dtype=np.float64) / 2.0


def line_intersections(
    p1: FloatArray, d1: FloatArray, p2: FloatArray, d2: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Intersections of the lines p1 + u d1 and p2 + v d2 (row-wise, (N, 2) each) and a
    mask of the non-parallel rows. u = ((p2 - p1) x d2) / (d1 x d2)."""
    den = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]  # d1 x d2
    ok = np.abs(den) > 1e-9
    w = p2 - p1
    num = w[:, 0] * d2[:, 1] - w[:, 1] * d2[:, 0]  # (p2 - p1) x d2
    u = np.where(ok, num / np.where(ok, den, 1.0), 0.0)
    return p1 + u[:, None] * d1, ok


def point_segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance from points p to segments [a, b] (row-wise, (N, 2) each):
    |p - (a + clip(((p - a) . (b - a)) / |b - a|^2, 0, 1) (b - a))|."""
    ab = b - a
    den = np.maximum(np.einsum("ij,ij->i", ab, ab), _EPS)
    u = np.clip(np.einsum("ij,ij->i", p - a, ab) / den, 0.0, 1.0)
    q = a + u[:, None] * ab
    return np.hypot(p[:, 0] - q[:, 0], p[:, 1] - q[:, 1])


def segments_intersect(s1: FloatArray, s2: FloatArray) -> BoolArray:
    """Row-wise: do the closed segments s1[i] and s2[i] cross or touch (orientation test)?"""
    a, b, c, d = s1[:, 0:2], s1[:, 2:4], s2[:, 0:2], s2[:, 2:4]

    def orient(p: FloatArray, q: FloatArray, r: FloatArray) -> FloatArray:
        return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    return (o1 * o2 <= 0.0) & (o3 * o4 <= 0.0)


def segment_distances(s1: FloatArray, s2: FloatArray) -> FloatArray:
    """Row-wise minimum distance between two segments: 0 if they cross, otherwise the
    smallest of the four endpoint-to-segment distances."""
    a, b, c, d = s1[:, 0:2], s1[:, 2:4], s2[:, 0:2], s2[:, 2:4]
    dist = np.minimum.reduce([
        point_segment_distance(a, c, d), point_segment_distance(b, c, d),
        point_segment_distance(c, a, b), point_segment_distance(d, a, b),
    ])
    return np.where(segments_intersect(s1, s2), 0.0, dist)


def max_endpoint_distances(s1: FloatArray, s2: FloatArray) -> FloatArray:
    """Row-wise largest distance between an endpoint of s1 and one of s2: the largest
    distance between any two points of the two segments (a convex-hull bound)."""
    pts1 = (s1[:, 0:2], s1[:, 2:4])
    pts2 = (s2[:, 0:2], s2[:, 2:4])
    return np.maximum.reduce([
        np.hypot(p[:, 0] - q[:, 0], p[:, 1] - q[:, 1]) for p in pts1 for q in pts2
    ])


def overlap_fractions(
    det: FloatArray, model: FloatArray, extent_tol_m: float = 0.0
) -> FloatArray:
    """Row-wise fraction of det[i] whose projection onto the line of model[i] falls inside
    the model segment lengthened by `extent_tol_m` at both ends:
    |[lo, hi] n [-tol, L + tol]| / (hi - lo), lo/hi the det endpoints' positions along u."""
    a = model[:, 0:2]
    u = directions(model)
    length = lengths(model)
    s1 = np.einsum("ij,ij->i", det[:, 0:2] - a, u)
    s2 = np.einsum("ij,ij->i", det[:, 2:4] - a, u)
    lo, hi = np.minimum(s1, s2), np.maximum(s1, s2)
    inside = np.minimum(hi, length + extent_tol_m) - np.maximum(lo, -extent_tol_m)
    return np.clip(inside, 0.0, None) / np.maximum(hi - lo, 1e-6)


# --------------------------------------------------------------------------- transforms


def anchored_offset(x: FloatArray, anchor_xy: FloatArray, p_xy: FloatArray) -> FloatArray:
    """e^ls R(yaw) (p - a): where the anchored transform x = (cx, cy, yaw, ln s) about the
    anchor a (`Sim2.to_anchored`) takes the point p, relative to c, the anchor's image
    (T(p) = c + this). x may be one hypothesis (4,) or a stack (H, 4); the result is (2,)
    or (H, 2)."""
    x = np.asarray(x, dtype=np.float64)
    d = np.asarray(p_xy, dtype=np.float64).reshape(2) - np.asarray(
        anchor_xy, dtype=np.float64).reshape(2)
    s = np.exp(x[..., 3])
    c, sn = np.cos(x[..., 2]), np.sin(x[..., 2])
    return np.stack([s * (c * d[0] - sn * d[1]), s * (sn * d[0] + c * d[1])], axis=-1)


@dataclass(frozen=True)
class Sim2:
    """A 2D similarity p' = s R(yaw) p + t; `scale` = 1 makes it rigid."""

    scale: float
    yaw_rad: float
    tx: float
    ty: float

    @staticmethod
    def identity() -> Sim2:
        return Sim2(1.0, 0.0, 0.0, 0.0)

    @property
    def rotation(self) -> FloatArray:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([[c, -s], [s, c]])

    @property
    def translation(self) -> FloatArray:
        return np.array([self.tx, self.ty])

    def apply(self, pts: FloatArray) -> FloatArray:
        """Transform (N, 2) points: p' = s R p + t."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        return np.asarray(self.scale * (p @ self.rotation.T) + self.translation)

    def apply_segments(self, segs: FloatArray) -> FloatArray:
        """Transform both endpoints of (N, 4) segments."""
        s = as_segments(segs)
        return np.hstack([self.apply(s[:, 0:2]), self.apply(s[:, 2:4])])

    def compose(self, other: Sim2) -> Sim2:
        """self o other: p -> self(other(p)) = s1 s2 R1 R2 p + s1 R1 t2 + t1."""
        t = self.scale * (self.rotation @ other.translation) + self.translation
        return Sim2(
            self.scale * other.scale,
            float(wrap_angle(self.yaw_rad + other.yaw_rad)),
            float(t[0]), float(t[1]),
        )

    def inverse(self) -> Sim2:
        """p = R^T (p' - t) / s."""
        r_t = self.rotation.T
        t = -(r_t @ self.translation) / self.scale
        return Sim2(1.0 / self.scale, float(wrap_angle(-self.yaw_rad)), float(t[0]), float(t[1]))

    def rigid_at(self, anchor_xy: FloatArray) -> Sim2:
        """The rigid transform that agrees with this one at `anchor_xy` (same rotation,
        same image of the anchor): t' = s R a + t - R a."""
        a = np.asarray(anchor_xy, dtype=np.float64).reshape(2)
        r = self.rotation
        t = self.scale * (r @ a) + self.translation - r @ a
        return Sim2(1.0, self.yaw_rad, float(t[0]), float(t[1]))

    def to_anchored(self, anchor_xy: FloatArray) -> FloatArray:
        """Anchored parameters x = (cx, cy, yaw, ln s), c = T(anchor): the form in which
        the matcher refines and the tracker filters (well conditioned near the anchor)."""
        c = self.apply(np.asarray(anchor_xy, dtype=np.float64).reshape(1, 2))[0]
        return np.array([c[0], c[1], self.yaw_rad, math.log(self.scale)])

    @staticmethod
    def from_anchored(x: FloatArray, anchor_xy: FloatArray) -> Sim2:
        """Inverse of `to_anchored`: T(p) = e^ls R(yaw) (p - a) + c, so t = c - s R a."""
        s = math.exp(float(x[3])) if len(x) > 3 else 1.0
        yaw = float(wrap_angle(float(x[2])))
        c, sn = math.cos(yaw), math.sin(yaw)
        a = np.asarray(anchor_xy, dtype=np.float64).reshape(2)
        tx = float(x[0]) - s * (c * a[0] - sn * a[1])
        ty = float(x[1]) - s * (sn * a[0] + c * a[1])
        return Sim2(s, yaw, tx, ty)

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.scale, self.yaw_rad, self.tx, self.ty)) \
            and self.scale > 0.0
