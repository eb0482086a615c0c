"""The live set of detected planes, kept from `/vio/planes` MarkerArray semantics (ROS-free).

Contract: each Marker is one vertical plane, `type = LINE_LIST` with exactly two points (its
floor footprint in `odom`; z is ignored); `id` (with `ns`) is its identity; `action` ADD (0)
adds or replaces it, DELETE (2) removes it, DELETEALL (3) clears all. A message carries
only the planes that changed. Markers that break the contract (another type, not two
points, a non-finite coordinate, a zero-length footprint, an unknown action, a foreign
frame) are dropped and counted by reason; they never remove a good plane.

Each plane also remembers its *line epoch*: the VIO path length at which its line (angle
and offset) last changed. A plane whose footprint only grows along its line keeps its
epoch; the matcher inflates the noise of a plane with the distance walked since then, since
VIO drift has moved the odom frame under it since it was registered. It also remembers
the path length at which it was last *re-observed* (any ADD of it: the detector extended it
through the current VIO pose, which it does only while the view lies within its
association tolerance of the plane's line): `working_set` counts a re-observed plane as no
older than `reobserved_age_m` plus the metres walked since, so a wall seen again on a
second lap is not thrown away as registered too long ago."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from indoorloc_core.geometry import rotmat_from_quat
from indoorloc_core.msgs import ACTION_ADD, ACTION_DELETE, ACTION_DELETEALL, LINE_LIST

from . import segments as sg
from .matcher import Detections
from .segments import FloatArray

PlaneKey = tuple[str, int]

#: footprints shorter than this (m) are degenerate
MIN_FOOTPRINT_M = 1e-3


@dataclass(frozen=True)
class PlaneUpdate:
    """One parsed marker: `action` ACTION_ADD with a segment, ACTION_DELETE, or
    ACTION_DELETEALL (key and segment unused)."""

    action: int
    key: PlaneKey
    segment: tuple[float, float, float, float] | None = None


def _marker_pose_matrix(mk: Any) -> tuple[FloatArray, FloatArray] | None:
    """(R, t) of a marker's pose, or None for the identity (the usual case). A zero
    quaternion (an unset pose) counts as the identity."""
    pose = getattr(mk, "pose", None)
    if pose is None:
        return None
    p, q = pose.position, pose.orientation
    t = np.array([float(p.x), float(p.y), float(p.z)])
    quat = (float(q.x), float(q.y), float(q.z), float(q.w))
    if not (np.isfinite(t).all() and all(math.isfinite(v) for v in quat)):
        raise ValueError("non-finite marker pose")
    norm = math.sqrt(sum(v * v for v in quat))
    identity_rot = norm < 1e-9 or (abs(abs(quat[3]) / norm - 1.0) < 1e-12)
    if identity_rot and not np.any(t):
        return None
    r = np.eye(3) if identity_rot else rotmat_from_quat(quat)
    return r, t


def plane_updates_from_markers(
    msg: Any, frame_id: str = "odom"
) -> tuple[list[PlaneUpdate], dict[str, int]]:
    """Parse a visualization_msgs/MarkerArray (rosbags or rclpy: attributes only) into
    plane updates, in message order, and the counts of markers dropped by reason."""
    out: list[PlaneUpdate] = []
    drops: dict[str, int] = {}

    def drop(reason: str) -> None:
        drops[reason] = drops.get(reason, 0) + 1

    markers = getattr(msg, "markers", None)
    if markers is None:
        drop("malformed")  # not a MarkerArray at all
        return out, drops
    for mk in markers:
        try:
            action = int(mk.action)
            key = (str(mk.ns), int(mk.id))
        except (AttributeError, TypeError, ValueError):
            drop("malformed")
            continue
        if action == ACTION_DELETEALL:
            out.append(PlaneUpdate(ACTION_DELETEALL, key))
            continue
        if action == ACTION_DELETE:
            out.append(PlaneUpdate(ACTION_DELETE, key))
            continue
        if action != ACTION_ADD:
            drop("action")
            continue
        frame = str(getattr(getattr(mk, "header", None), "frame_id", "") or "")
        if frame and frame.lstrip("/") != frame_id:
            drop("frame")
            continue
        if int(getattr(mk, "type", -1)) != LINE_LIST:
            drop("type")
            continue
        pts = list(getattr(mk, "points", None) or ())
        if len(pts) != 2:
            drop("points")
            continue
        try:
            xyz = np.array([[float(p.x), float(p.y), float(p.z)] for p in pts])
            pose = _marker_pose_matrix(mk)
        except (AttributeError, TypeError, ValueError):
            drop("nan")
            continue
        if not np.isfinite(xyz[:, :2]).all():
            drop("nan")
            continue
        if pose is not None:
            xyz = np.nan_to_num(xyz) @ pose[0].T + pose[1]
        seg = (float(xyz[0, 0]), float(xyz[0, 1]), float(xyz[1, 0]), float(xyz[1, 1]))
        if math.hypot(seg[2] - seg[0], seg[3] - seg[1]) < MIN_FOOTPRINT_M:
            drop("degenerate")
            continue
        out.append(PlaneUpdate(ACTION_ADD, key, seg))
    return out, drops


@dataclass
class _Plane:
    seg: tuple[float, float, float, float]
    first_ns: int
    update_ns: int
    epoch_ns: int
    epoch_path_m: float
    seen_path_m: float  # path length at its last ADD (re-observation)


class PlaneSet:
    """The detected planes currently alive, by (ns, id)."""

    def __init__(self, frame_id: str = "odom", line_change_angle_rad: float = math.radians(0.5),
                 line_change_m: float = 0.02) -> None:
        self.frame_id = frame_id
        self.line_change_angle_rad = line_change_angle_rad
        self.line_change_m = line_change_m
        self._planes: dict[PlaneKey, _Plane] = {}
        self.drops: dict[str, int] = {}
        self.messages = 0
        self._cache: tuple[list[PlaneKey], FloatArray, FloatArray, FloatArray] | None = None
        self._seen: FloatArray | None = None

    def __len__(self) -> int:
        return len(self._planes)

    def __contains__(self, key: object) -> bool:
        return key in self._planes

    @property
    def dropped(self) -> int:
        """Markers dropped so far (all reasons)."""
        return sum(self.drops.values())

    def segment(self, key: PlaneKey) -> tuple[float, float, float, float]:
        return self._planes[key].seg

    def apply_message(self, msg: Any, stamp_ns: int, path_m: float) -> int:
        """Apply one MarkerArray; returns the number of planes added, replaced or removed."""
        updates, drops = plane_updates_from_markers(msg, self.frame_id)
        for k, v in drops.items():
            self.drops[k] = self.drops.get(k, 0) + v
        self.messages += 1
        return self.apply(updates, stamp_ns, path_m)

    def apply(self, updates: Iterable[PlaneUpdate], stamp_ns: int, path_m: float) -> int:
        """Apply parsed updates in order (ADD replaces, DELETE removes, DELETEALL clears)."""
        changed = 0
        for u in updates:
            if u.action == ACTION_DELETEALL:
                changed += len(self._planes)
                self._planes.clear()
            elif u.action == ACTION_DELETE:
                if self._planes.pop(u.key, None) is not None:
                    changed += 1
            elif u.segment is not None:
                old = self._planes.get(u.key)
                if old is None:
                    self._planes[u.key] = _Plane(u.segment, stamp_ns, stamp_ns, stamp_ns, path_m,
                                                 path_m)
                else:
                    if self._line_changed(old.seg, u.segment):
                        old.epoch_ns, old.epoch_path_m = stamp_ns, path_m
                    old.seg = u.segment
                    old.update_ns = stamp_ns
                    old.seen_path_m = path_m
                changed += 1
        if changed:
            self._cache = self._seen = None
        return changed

    def _line_changed(self, a: tuple[float, ...], b: tuple[float, ...]) -> bool:
        """Did the line move (angle by more than line_change_angle, or either footprint's
        midpoint by more than line_change_m off the other's line), beyond mere growth?"""
        sa, sb = sg.as_segments(a), sg.as_segments(b)
        dang = abs(float(sg.line_angle_diff(sg.line_angles(sa), sg.line_angles(sb))[0]))
        if dang > self.line_change_angle_rad:
            return True
        for s, t in ((sa, sb), (sb, sa)):
            n = sg.normals(sg.directions(t))[0]
            off = abs(float(n @ (sg.midpoints(s)[0] - t[0, 0:2])))
            if off > self.line_change_m:
                return True
        return False

    def arrays(self) -> tuple[list[PlaneKey], FloatArray, FloatArray, FloatArray]:
        """(keys, segments (N, 4), epoch path lengths (N,), last-update stamps (N,) as
        float ns) of the live planes, in a stable order."""
        if self._cache is None:
            keys = list(self._planes)
            if keys:
                segs = np.array([self._planes[k].seg for k in keys], dtype=np.float64)
                ep = np.array([self._planes[k].epoch_path_m for k in keys], dtype=np.float64)
                up = np.array([self._planes[k].update_ns for k in keys], dtype=np.float64)
            else:
                segs, ep, up = np.zeros((0, 4)), np.zeros(0), np.zeros(0)
            self._cache = (keys, segs, ep, up)
        return self._cache

    def seen_paths(self) -> FloatArray:
        """(N,) the path length at each live plane's last re-observation (ADD), in the
        order of `arrays`."""
        if self._seen is None:
            keys = self.arrays()[0]
            self._seen = np.array([self._planes[k].seen_path_m for k in keys],
                                  dtype=np.float64)
        return self._seen


@dataclass(frozen=True)
class WorkingSetConfig:
    """Which live planes a match uses, and how much each is trusted."""

    radius_m: float = 20.0
    """Planes farther than this from the device (in odom) are left out."""
    max_planes: int = 40
    """At most this many planes (the most informative: length / sigma^2)."""
    min_length_m: float = 0.3
    max_path_m: float = 50.0
    """Planes whose line was registered more than this many metres of walking ago."""
    noise_m: float = 0.05
    drift_per_m: float = 0.02
    """sigma = hypot(noise_m, drift_per_m * age), age: metres walked since the line's
    epoch, ..."""
    reobserved_age_m: float = 5.0
    """... but at most this plus the metres walked since the plane was last re-observed
    (the same age is compared with max_path_m); inf = re-observation does not count."""


def working_set(planes: PlaneSet, device_xy: FloatArray, path_m: float,
                cfg: WorkingSetConfig) -> Detections:
    """The detections for one match: live planes near the device, recent enough in path
    length, each with noise sigma_i = hypot(noise, drift_per_m * age_i), age_i =
    min(path - epoch_i, path - seen_i + reobserved_age_m) (seen_i: its last re-observation;
    the detector extends a plane only through a view that lies within its association
    tolerance of the plane's line, so VIO drift across it since then is bounded)."""
    keys, segs, epoch, _ = planes.arrays()
    if segs.shape[0] == 0:
        return Detections(np.zeros((0, 4)), 0.05)
    dev = np.broadcast_to(np.asarray(device_xy, dtype=np.float64).reshape(1, 2), (segs.shape[0], 2))
    dist = sg.point_segment_distance(dev, segs[:, 0:2], segs[:, 2:4])
    age = np.maximum(np.minimum(float(path_m) - epoch,
                                float(path_m) - planes.seen_paths() + cfg.reobserved_age_m), 0.0)
    length = sg.lengths(segs)
    ok = (dist <= cfg.radius_m) & (age <= cfg.max_path_m) & (length >= cfg.min_length_m)
    idx = np.nonzero(ok)[0]
    sigma = np.hypot(cfg.noise_m, cfg.drift_per_m * age[idx])
    if idx.size > cfg.max_planes:
        info = np.minimum(length[idx], 5.0) / sigma**2
        pick = np.sort(np.argsort(-info, kind="stable")[: cfg.max_planes])
        idx, sigma = idx[pick], sigma[pick]
    dets = Detections(segs[idx], sigma, tuple(keys[int(i)] for i in idx),
                      cfg.drift_per_m * age[idx])
    dets.set_reference_sigma(cfg.noise_m)
    return dets
