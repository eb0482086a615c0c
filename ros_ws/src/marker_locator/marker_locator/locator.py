"""The marker locator's per-frame pipeline (ROS-free): the one object the node, the offline
runner, `marker samples` and the benchmark all drive.

    locator = MarkerLocator(LocatorConfig(...), DistanceNet.load(), CovarianceModel.load())
    locator.set_markers(specs)                     # from /map/markers
    locator.on_imu(imu_sample(msg, stamp_ns))      # every /imu/data message
    result = locator.process(stamp_ns, gray, camera)   # every image
    result.fixes["mlp"]                            # a MarkerFix, or absent (result.refused)

Per frame: detect tags; keep those in the marker table (others are counted); undistort
their corners; estimate each tag's distance (pinhole, network, PnP); get the camera's
rotation from gravity and a heading (an external one, IMU orientation or `/pdr/odom`, or
the tags' own through the resection); turn distance + bearing + rotation into the camera's
position, combine the tags, and move from the camera to base_link."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from indoorloc_core.mapsrc import MarkerSpec

from .attitude import (
    GravityFilter,
    HeadingTracker,
    ImuSample,
    Mounting,
    TrackerConfig,
    VioSample,
    camera_yaw_from_orientation,
)
from .detection import Detection, DetectorConfig, TagDetector
from .errors import MarkerLocatorError
from .estimators import DistanceNet, center_ray, features, pinhole_distance, pitch_from_up
from .fixes import METHODS, CovarianceModel, Sighting, combine, sighting, viewing_angle
from .images import CameraModel
from .resection import (
    CameraPose,
    Resolution,
    ResolveConfig,
    TagObservation,
    camera_rotation,
    resolve,
    skew,
    tag_frame,
    yaw_of,
)

FloatArray = NDArray[np.float64]
HEADING_SOURCES = ("auto", "tag", "imu", "pdr")


@dataclass(frozen=True)
class LocatorConfig:
    """Everything the pipeline needs besides the model files (the node's parameters)."""

    method: str = "mlp"
    heading_source: str = "auto"
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    resolve: ResolveConfig = field(default_factory=ResolveConfig)
    mounting: Mounting = field(default_factory=Mounting.from_params)
    imu_yaw_offset_rad: float = 0.0  # map yaw of the IMU orientation's world x axis
    pdr_yaw_offset_rad: float = 0.0  # map yaw of pdr_odom's x axis
    external_heading_sigma_rad: float = math.radians(5.0)  # when a source gives none
    heading_max_age_s: float = 1.0
    gravity_tau_s: float = 1.0
    gravity_max_gap_s: float = 0.5
    track_heading: bool = True
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    track_max_sigma_rad: float = math.radians(2.0)
    heading_gate_sigma: float = 4.0  # tag and other heading further apart: no fix
    min_distance_m: float = 0.2
    max_distance_m: float = 15.0
    max_sigma_m: float = 5.0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise MarkerLocatorError(f"method {self.method!r} is not one of {', '.join(METHODS)}")
        if self.heading_source not in HEADING_SOURCES:
            raise MarkerLocatorError(f"heading_source {self.heading_source!r} is not one of "
                                     f"{', '.join(HEADING_SOURCES)}")


@dataclass(frozen=True)
class TagEstimate:
    """One detected tag of the table in one frame, with its distance estimates."""

    spec: MarkerSpec
    corners_px: FloatArray  # as detected (distorted pixels)
    corners_ideal: FloatArray  # undistorted pixels of the same K
    corners_n: FloatArray  # normalised image coordinates
    ray: FloatArray  # unit ray through the tag's centre, camera frame
    pitch_rad: float
    features: FloatArray  # the network's inputs
    distances: dict[str, float]  # method -> distance (m)


@dataclass(frozen=True)
class MarkerFix:
    """A device pose from one frame: base_link in map with its 6x6 covariance over
    (x, y, z, roll, pitch, yaw), rotations about the map's axes."""

    stamp_ns: int
    method: str
    heading_source: str  # "imu", "pdr" or "tag"
    p_base: FloatArray
    r_map_base: FloatArray
    cov: FloatArray
    p_cam: FloatArray
    r_map_cam: FloatArray
    tag_ids: tuple[int, ...]
    distances_m: tuple[float, ...]
    angles_rad: tuple[float, ...]
    resolution: str  # resection status ("" when no resection was needed)

    @property
    def sigma_xy_m(self) -> float:
        """sqrt of the larger eigenvalue of the horizontal position covariance."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self.cov[0:2, 0:2]))))


@dataclass
class FrameResult:
    """What one frame gave: tags of the table, unknown ids, the resection, the fixes."""

    tags: list[TagEstimate] = field(default_factory=list)
    unknown_ids: list[int] = field(default_factory=list)
    resolution: Resolution | None = None
    fixes: dict[str, MarkerFix] = field(default_factory=dict)
    refused: dict[str, str] = field(default_factory=dict)  # method -> reason


@dataclass
class LocatorStats:
    frames: int = 0
    tags: int = 0
    unknown_ids: int = 0
    fixes: int = 0
    refused: dict[str, int] = field(default_factory=dict)


class MarkerLocator:
    """The pipeline's state: detector, marker table, gravity filter, heading sources."""

    def __init__(self, config: LocatorConfig, net: DistanceNet | None,
                 cov_model: CovarianceModel) -> None:
        self.config = config
        self.net = net
        self.cov_model = cov_model
        self.detector = TagDetector(config.detector)
        self.gravity = GravityFilter(config.gravity_tau_s, config.gravity_max_gap_s)
        self.table: dict[int, MarkerSpec] = {}
        self._imu_orientation: tuple[int, tuple[float, float, float, float], float | None] | None
        self._imu_orientation = None
        self._pdr: tuple[int, tuple[float, float, float, float], float | None] | None = None
        self.tracker = HeadingTracker(config.tracker)
        self.stats = LocatorStats()

    # ---------------------------------------------------------------- inputs
    def set_markers(self, specs: Iterable[MarkerSpec]) -> None:
        self.table = {int(s.id): s for s in specs}

    def on_imu(self, s: ImuSample) -> None:
        """One `/imu/data` sample: gravity filter, IMU orientation, heading tracker."""
        self.gravity.update(s.stamp_ns, s.accel, s.gyro)
        if s.orientation is not None:
            self._imu_orientation = (s.stamp_ns, s.orientation, s.yaw_var_rad2)
        if self.config.track_heading:
            self.tracker.on_gyro(s.stamp_ns, s.gyro, self.gravity.up_at(s.stamp_ns))

    def on_vio(self, s: VioSample) -> None:
        """One `/vio/odom` orientation: the heading tracker's rotation between frames."""
        if self.config.track_heading:
            self.tracker.on_vio(s)

    def on_pdr(self, stamp_ns: int, quat: tuple[float, float, float, float],
               yaw_var_rad2: float | None) -> None:
        """One `/pdr/odom` orientation (base_link in pdr_odom)."""
        self._pdr = (stamp_ns, quat, yaw_var_rad2)

    def up_cam(self, stamp_ns: int) -> FloatArray | None:
        """Up direction in camera coordinates at `stamp_ns` (None: not known)."""
        up_b = self.gravity.up_at(stamp_ns)
        if up_b is None:
            return None
        return np.asarray(self.config.mounting.r_base_cam.T @ up_b)

    def external_heading(self, stamp_ns: int) -> tuple[float, float, str] | None:
        """(map yaw of the optical axis, sigma, source) from the IMU's orientation ("auto",
        "imu") or /pdr/odom ("pdr") when fresh; None otherwise."""
        c = self.config
        # "auto" takes the IMU's own orientation only: /pdr/odom is opt-in ("pdr"), since the
        # fused filter behind it also consumes these fixes (a loop), and its yaw is magnetic
        sources = ["pdr"] if c.heading_source == "pdr" else ["imu"]
        for src in sources:
            entry = self._imu_orientation if src == "imu" else self._pdr
            if entry is None or abs(stamp_ns - entry[0]) * 1e-9 > c.heading_max_age_s:
                continue
            yaw = camera_yaw_from_orientation(entry[1], c.mounting.r_base_cam)
            if yaw is None:
                continue
            offset = c.imu_yaw_offset_rad if src == "imu" else c.pdr_yaw_offset_rad
            sigma = math.sqrt(entry[2]) if entry[2] is not None else c.external_heading_sigma_rad
            return math.atan2(math.sin(yaw + offset), math.cos(yaw + offset)), sigma, src
        return None

    def tracked_heading(self, stamp_ns: int) -> tuple[float, float] | None:
        """(yaw of the optical axis, sigma) of the heading tracker (the last confident tag
        headings carried by the gyro), or None."""
        if not self.config.track_heading:
            return None
        p = self.tracker.prior(stamp_ns, self.config.mounting.r_base_cam)
        return None if p is None else (p[0], p[1])

    # ---------------------------------------------------------------- per frame
    def estimate_tags(self, gray: NDArray[np.uint8], camera: CameraModel,
                      up_cam: FloatArray | None, want_net: bool,
                      detections: Sequence[Detection] | None = None
                      ) -> tuple[list[TagEstimate], list[int]]:
        """Detect (unless `detections` of `gray` are given) and measure the tags of the
        table in one frame; also the unknown ids."""
        tags: list[TagEstimate] = []
        unknown: list[int] = []
        pitch = pitch_from_up(up_cam)
        for det in self.detector.detect(gray) if detections is None else detections:
            spec = self.table.get(det.tag_id)
            if spec is None:
                unknown.append(det.tag_id)
                continue
            cn = camera.normalized(det.corners)
            if not np.all(np.isfinite(cn)):
                continue
            ideal = np.column_stack([camera.k[0, 0] * cn[:, 0] + camera.k[0, 1] * cn[:, 1]
                                     + camera.k[0, 2], camera.k[1, 1] * cn[:, 1] + camera.k[1, 2]])
            d_pin = pinhole_distance(cn, spec.size_m)
            x = features(cn, spec.size_m, pitch)
            dist = {"pinhole": d_pin}
            if want_net and self.net is not None:
                dist["mlp"] = float(self.net.distance(x, spec.size_m)[0])
            tags.append(TagEstimate(spec, det.corners, ideal, cn, center_ray(cn), pitch, x, dist))
        return tags, unknown

    def process(self, stamp_ns: int, gray: NDArray[np.uint8], camera: CameraModel,
                methods: Sequence[str] | None = None,
                detections: Sequence[Detection] | None = None) -> FrameResult:
        """Run the whole pipeline on one grayscale frame (see the module doc); with
        `detections`, the tags already detected in it (`TagDetector.detect(gray)`)."""
        c = self.config
        want = tuple(methods) if methods is not None else (c.method,)
        self.stats.frames += 1
        up_cam = self.up_cam(stamp_ns)
        tags, unknown = self.estimate_tags(gray, camera, up_cam, "mlp" in want, detections)
        self.stats.unknown_ids += len(unknown)
        self.stats.tags += len(tags)
        out = FrameResult(tags, unknown)
        if not tags:
            return out
        ext = self.external_heading(stamp_ns) if c.heading_source != "tag" else None
        track = self.tracked_heading(stamp_ns) if c.heading_source == "auto" else None
        # the resection runs whenever its pose or heading may be used: for the PnP method,
        # and for the tags' own heading (alone, or fused with others in "auto")
        if "pnp" in want or ext is None or up_cam is None or c.heading_source in ("auto", "tag"):
            prior = (ext[0], ext[1]) if ext is not None else self.tracked_heading(stamp_ns)
            obs = [TagObservation(t.spec, t.corners_ideal) for t in tags]
            out.resolution = resolve(obs, camera.k, up_cam, c.resolve, prior)
            # the resection's distance is (nearly) the same in both poses of an ambiguous
            # view: it is an estimate even when the pose is refused
            pose = out.resolution.pose or (out.resolution.candidates[0]
                                           if out.resolution.candidates else None)
            if pose is not None:
                for t in tags:
                    t.distances["pnp"] = float(np.linalg.norm(
                        np.array([t.spec.x, t.spec.y, t.spec.z]) - pose.p_map_cam))
        # the tracker takes this frame's tag heading first: its posterior is then the
        # frame's heading (tag and track fused once, with their shared systematic error)
        fused = False
        if out.resolution is not None and self._maybe_track(stamp_ns, out.resolution, tags) \
                and track is not None:
            track = self.tracked_heading(stamp_ns)
            fused = track is not None
        sigma_b = self.cov_model.bearing_sigma_px / math.sqrt(camera.fx * camera.fy)
        for method in want:
            if method not in METHODS:
                raise MarkerLocatorError(f"unknown method {method!r}")
            fix, reason = self._fix(stamp_ns, method, tags, ext, track, up_cam,
                                    out.resolution, sigma_b, fused)
            if fix is None:
                out.refused[method] = reason
                self.stats.refused[reason] = self.stats.refused.get(reason, 0) + 1
            else:
                out.fixes[method] = fix
                self.stats.fixes += 1
        return out

    def tag_yaw_sigma(self, pose: CameraPose, tags: Sequence[TagEstimate]) -> float:
        """Sigma of the heading a resected pose gives (`CovarianceModel.tag_yaw_sigma`),
        the viewing angle taken at the tag of the longest image perimeter."""
        best = max(tags, key=lambda t: float(np.linalg.norm(
            t.corners_ideal - np.roll(t.corners_ideal, -1, axis=0), axis=1).sum()))
        theta = viewing_angle(pose.p_map_cam, np.array([best.spec.x, best.spec.y, best.spec.z]),
                              best.spec.normal)
        return self.cov_model.tag_yaw_sigma(math.sqrt(max(float(pose.cov[2, 2]), 1e-12)), theta)

    def _maybe_track(self, stamp_ns: int, res: Resolution, tags: Sequence[TagEstimate]
                     ) -> bool:
        """Feed the tracker with a heading the resection found on its own (one candidate,
        or one clearly cheaper) and that is precise enough; True when the tracker took it
        (its posterior then holds this frame's heading)."""
        c = self.config
        pose = res.pose
        if not c.track_heading or pose is None or res.status not in ("unique", "margin"):
            return False
        sigma = self.tag_yaw_sigma(pose, tags)
        if not sigma <= c.track_max_sigma_rad or self.gravity.stamp_ns is None:
            return False
        key = tuple(sorted(t.spec.id for t in tags))
        rho = self.cov_model.tag_yaw_corr  # the share of the variance views of a tag share
        kind = self.tracker.update(stamp_ns, pose.r_map_cam @ c.mounting.r_base_cam.T,
                                   pose.yaw_rad, sigma * math.sqrt(1.0 - rho),
                                   c.mounting.r_base_cam, key, sigma * math.sqrt(rho))
        return kind == "update"

    def heading(
        self, ext: tuple[float, float, str] | None, track: tuple[float, float] | None,
        up_cam: FloatArray | None, res: Resolution | None, tags: Sequence[TagEstimate],
        fused: bool = False,
    ) -> tuple[FloatArray, float, str] | str:
        """(R_map_cam, sigma_yaw, source) for the distance estimators, or the reason there
        is none.

        "tag": the resection's rotation. "imu" / "pdr": gravity + that source's yaw, else
        the tags. "auto": the tags' heading fused with the IMU orientation's (or, without
        one, with the tracker's) by inverse variance,
            yaw = yaw_t + w (yaw_e - yaw_t),  w = s_t^2 / (s_t^2 + s_e^2),
            s^2 = s_t^2 s_e^2 / (s_t^2 + s_e^2),
        or whichever of them exists. `source` names what was used ("tag", "imu", "pdr",
        "track", "tag+imu", ...). Two headings more than `heading_gate_sigma` combined
        sigmas apart are a conflict (a wrong resection mode or a disturbed compass): no
        heading ("heading_conflict"). `fused`: the tracker has already taken this frame's
        tag heading, so `track` (its posterior) is used as it is ("tag+track")."""
        c = self.config
        if fused and track is not None and up_cam is not None and ext is None:
            return camera_rotation(up_cam, track[0]), track[1], "tag+track"
        tag = None
        if res is not None and res.pose is not None:
            tag = (res.pose.r_map_cam, self.tag_yaw_sigma(res.pose, tags))
        other = None
        if ext is not None:
            other = (ext[0], ext[1], ext[2])
        elif track is not None and c.heading_source == "auto":
            other = (track[0], track[1], "track")
        if other is None or up_cam is None or c.heading_source == "tag":
            if tag is not None:
                return tag[0], tag[1], "tag"
            return res.status if res is not None else "no_heading"
        if tag is None or c.heading_source in ("imu", "pdr"):
            return camera_rotation(up_cam, other[0]), other[1], other[2]
        yaw_t, s_t = yaw_of(tag[0]), tag[1]
        yaw_e, s_e = other[0], other[1]
        d = math.atan2(math.sin(yaw_e - yaw_t), math.cos(yaw_e - yaw_t))
        if abs(d) > c.heading_gate_sigma * math.hypot(s_t, s_e):
            return "heading_conflict"
        w = s_t * s_t / (s_t * s_t + s_e * s_e)
        sigma = math.sqrt(s_t * s_t * s_e * s_e / (s_t * s_t + s_e * s_e))
        return camera_rotation(up_cam, yaw_t + w * d), sigma, f"tag+{other[2]}"

    def _fix(
        self, stamp_ns: int, method: str, tags: list[TagEstimate],
        ext: tuple[float, float, str] | None, track: tuple[float, float] | None,
        up_cam: FloatArray | None, res: Resolution | None, sigma_b: float,
        fused: bool = False,
    ) -> tuple[MarkerFix | None, str]:
        c = self.config
        used = [t for t in tags if method in t.distances
                and c.min_distance_m <= t.distances[method] <= c.max_distance_m]
        if not used:
            return None, "no_tag_in_range" if any(method in t.distances for t in tags) else (
                "no_estimate" if method != "pnp" or res is None else res.status)
        cm = self.cov_model
        sigma_tilt = c.resolve.sigma_tilt_rad
        if method == "pnp":
            if res is None or res.pose is None:
                return None, res.status if res is not None else "no_resection"
            pose: CameraPose = res.pose
            r_mc, p_cam = pose.r_map_cam, pose.p_map_cam
            s2 = cm.pose_scale ** 2
            cov_dp = pose.cov * s2  # (d_rot, p)
            cov6 = np.zeros((6, 6))
            cov6[0:3, 0:3] = cov_dp[3:6, 3:6]
            cov6[3:6, 3:6] = cov_dp[0:3, 0:3]
            cov6[0:3, 3:6] = cov_dp[3:6, 0:3]
            cov6[3:6, 0:3] = cov_dp[0:3, 3:6]
            source = "tag"
            status = res.status
        else:
            heading = self.heading(ext, track, up_cam, res, tags, fused)
            if isinstance(heading, str):
                return None, heading
            r_mc, sigma_yaw, source = heading
            status = res.status if res is not None and source.startswith("tag") else ""
            sights: list[Sighting] = []
            for t in used:
                _, center = tag_frame(t.spec)
                sights.append(sighting(
                    t.spec.id, center, t.spec.normal, t.distances[method], t.ray, r_mc,
                    lambda d, th, m=method: cm.radial_sigma(m, d, th), sigma_b, sigma_tilt,
                    cm.lateral_sigma(t.distances[method])))
            p_cam, cov_p, cov_p_yaw = combine(sights, sigma_yaw)
            cov6 = np.zeros((6, 6))
            cov6[0:3, 0:3] = cov_p
            cov6[0:3, 5] = cov6[5, 0:3] = cov_p_yaw
            cov6[3, 3] = cov6[4, 4] = sigma_tilt ** 2
            cov6[5, 5] = sigma_yaw ** 2
        # camera -> base_link: R_mb = R_mc R_bc^T, p_b = p_c - R_mb t_bc; the lever arm
        # turns rotation errors into position errors: dp_b = [R_mb t_bc]x d_rot
        mnt = c.mounting
        r_mb = r_mc @ mnt.r_base_cam.T
        lever = r_mb @ mnt.t_base_cam
        p_base = p_cam - lever
        if np.any(lever != 0.0):
            a = np.eye(6)
            a[0:3, 3:6] = skew(lever)
            cov6 = a @ cov6 @ a.T
        floor = cm.floor_m ** 2
        for i in range(3):
            cov6[i, i] = max(cov6[i, i], floor)
        cov6 = 0.5 * (cov6 + cov6.T)
        if not (np.all(np.isfinite(cov6)) and np.all(np.isfinite(p_base))
                and np.all(np.isfinite(r_mb))):
            return None, "not_finite"
        fix = MarkerFix(
            stamp_ns, method, source, p_base, r_mb, cov6, p_cam, r_mc,
            tuple(t.spec.id for t in used), tuple(t.distances[method] for t in used),
            tuple(viewing_angle(p_cam, np.array([t.spec.x, t.spec.y, t.spec.z]), t.spec.normal)
                  for t in used),
            status,
        )
        if fix.sigma_xy_m > c.max_sigma_m:
            return None, "too_uncertain"
        return fix, ""
