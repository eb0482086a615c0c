"""marker_locator component (ROS-free): fiducial detection and image-based position fixes.

Inputs: camera frames (`/camera/image/compressed`, JPEG/PNG, or raw `/camera/image`:
mono8 / bgr8 / rgb8) with `/camera/camera_info`; `/imu/data` (gravity, gyro, optional
orientation); the marker table `/map/markers` (latched, from map_server); optionally
`/pdr/odom` for its heading; optionally `/vio/odom`, whose rotation between frames carries
the heading tracker's heading. Output: `/marker_locator/fix`, the base_link pose in `map`
from one frame's tags, with a covariance from the calibrated error model.

All the work is done by `locator.MarkerLocator` (the same object `marker samples` and the
benchmark drive); this file converts messages, keeps the counters and tells the user once
about each kind of problem: a bad or unsupported image (dropped, counted by kind), no
CameraInfo, no marker table, tag ids not in the table, a bad CameraInfo. Nothing is
published that is not finite; a frame that does not give a fix publishes nothing.

Same results live and offline: a frame's gravity and carried heading must be those of the
IMU samples up to the frame's stamp, whatever order the middleware delivers the topics in.
So IMU samples are held `IMU_LAG_S` (stamp time) before they are applied, and a frame waits
until an IMU sample at or after its stamp has arrived (one topic arrives in order, so all
those before it have then too), or `gravity_max_gap_s` of later messages have passed
without one, or there is no IMU at all; then the samples up to its stamp are
applied, in stamp order, and it is processed (its tags were detected as it arrived:
detection needs no IMU context, so it overlaps the wait). The offline runner delivers in
stamp order, so there a frame stamped with an IMU sample's stamp waits for nothing (else
for the next sample, 10 ms at 100 Hz); live it absorbs the topics' relative delays."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

from indoorloc_core import msgs
from indoorloc_core.component import Component, Output, ParameterError, ParamSpec
from indoorloc_core.errors import IndoorlocError

from .attitude import ImuSample, Mounting, TrackerConfig, VioSample, imu_sample, vio_sample
from .detection import DetectorConfig, TagDetector
from .errors import ImageError
from .estimators import DistanceNet
from .fixes import METHODS, CovarianceModel
from .frames import Frame, FrameAssembler
from .images import gray_from_compressed, gray_from_image
from .locator import HEADING_SOURCES, LocatorConfig, MarkerLocator
from .messages import fix_message, markers_from_array, pose_orientation
from .resection import ResolveConfig

FIX_TOPIC = "/marker_locator/fix"
COMPRESSED_TOPIC = "/camera/image/compressed"
RAW_TOPIC = "/camera/image"
INFO_TOPIC = "/camera/camera_info"
IMU_TOPIC = "/imu/data"
MARKERS_TOPIC = "/map/markers"
PDR_TOPIC = "/pdr/odom"
VIO_TOPIC = "/vio/odom"
#: IMU samples are applied this long (stamp time) after the newest one, so that a frame
#: delivered late still sees exactly the IMU state at its stamp
IMU_LAG_S = 0.25

PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("method", "mlp", "distance estimator of the published fix: pinhole (f W / w), "
              "mlp (the distance network) or pnp (resection)", choices=METHODS),
    ParamSpec("model_file", "", "distance network (JSON, `marker train`); empty: the "
              "packaged default"),
    ParamSpec("covariance_file", "", "covariance calibration (JSON, `marker calibrate`); "
              "empty: the packaged default"),
    ParamSpec("tag_family", "tag36h11", "fiducial family (AprilTag names tag36h11, tag25h9, "
              "tag16h5, ... or aruco_4x4_50 ...)"),
    ParamSpec("max_corrected_bits", 3, "reject tags whose code needed more corrected bits",
              min=0, max=12),
    ParamSpec("min_perimeter_px", 32.0, "reject tags with a smaller image perimeter (px)",
              min=4.0, max=10000.0),
    ParamSpec("refine_window_modules", 1.0, "sub-pixel corner window, in tag modules",
              min=0.05, max=5.0),
    ParamSpec("refine_window_max_px", 5, "cap of the sub-pixel corner half-window (px)",
              min=1, max=50),
    ParamSpec("border_distance_px", 3, "ignore tags with a corner this close to the image "
              "border (px)", min=0, max=100),
    ParamSpec("heading_source", "auto", "heading for pinhole/mlp fixes: auto (the tags' "
              "own fused with the IMU orientation, else with the gyro-carried one), tag, imu "
              "or pdr (/pdr/odom)", choices=HEADING_SOURCES),
    ParamSpec("imu_yaw_offset_deg", 0.0, "map yaw of the IMU orientation's world x axis "
              "(deg)", min=-360.0, max=360.0),
    ParamSpec("pdr_yaw_offset_deg", 0.0, "map yaw of pdr_odom's x axis (magnetic east): "
              "minus the declination for a true-north map (deg)", min=-360.0, max=360.0),
    ParamSpec("heading_sigma_deg", 5.0, "sigma of an external heading that gives none "
              "(deg)", min=0.01, max=180.0),
    ParamSpec("heading_max_age_s", 1.0, "external headings older than this are not used (s)",
              min=0.0, max=60.0),
    ParamSpec("track_heading", True, "the heading tracker: carry the confident tag "
              "headings by /vio/odom or the bias-corrected gyro (a Kalman filter that learns "
              "the gyro bias)"),
    ParamSpec("track_max_age_s", 60.0, "how long a carried heading is used (s)", min=0.0,
              max=3600.0),
    ParamSpec("track_gyro_noise_deg_per_sqrt_s", 0.01, "the tracker's gyro angle random "
              "walk (deg/sqrt(s))", min=0.0, max=10.0),
    ParamSpec("track_gyro_bias_sigma_deg_per_s", 1.0, "prior sigma of each gyro-bias axis "
              "before tags teach it (deg/s)", min=0.0, max=30.0),
    ParamSpec("track_gyro_bias_rw_deg_per_s_sqrt_s", 0.002, "random walk of the gyro bias "
              "(deg/s/sqrt(s))", min=0.0, max=1.0),
    ParamSpec("track_gyro_scale_sigma", 0.01, "prior sigma of the gyro's scale-factor error "
              "(fraction)", min=0.0, max=0.5),
    ParamSpec("track_vio_yaw_noise_deg_per_sqrt_s", 0.5, "yaw random walk of a heading "
              "carried by /vio/odom's rotation (deg/sqrt(s))", min=0.0, max=10.0),
    ParamSpec("track_tag_error_tau_s", 10.0, "correlation time of the heading error that "
              "successive views of the same tags share (s)", min=0.01, max=3600.0),
    ParamSpec("track_vio_timeout_s", 0.2, "/vio/odom older than this: the gyro carries the "
              "heading (s)", min=0.0, max=10.0),
    ParamSpec("gravity_tau_s", 1.0, "time constant of the gravity filter (s)", min=0.01,
              max=60.0),
    ParamSpec("gravity_max_gap_s", 0.5, "an IMU gap longer than this restarts the gravity "
              "filter (s)", min=0.01, max=10.0),
    ParamSpec("tilt_sigma_deg", 1.5, "accuracy of the gravity direction (deg)", min=0.01,
              max=45.0),
    ParamSpec("ambiguity_margin_chi2", 16.0, "a resection pose wins when its chi-square is "
              "lower by this much", min=0.0, max=1000.0),
    ParamSpec("ambiguity_max_sigma", 2.0, "two poses closer than this (Mahalanobis) are "
              "merged, further apart the frame is refused", min=0.0, max=100.0),
    ParamSpec("min_distance_m", 0.2, "ignore tags nearer than this (m)", min=0.0, max=100.0),
    ParamSpec("max_distance_m", 15.0, "ignore tags further than this (m)", min=0.1,
              max=1000.0),
    ParamSpec("max_sigma_m", 5.0, "withhold fixes with a larger horizontal sigma (m)",
              min=0.01, max=1000.0),
    ParamSpec("camera_x_m", 0.0, "camera centre in base_link, x (m)", min=-10.0, max=10.0),
    ParamSpec("camera_y_m", 0.0, "camera centre in base_link, y (m)", min=-10.0, max=10.0),
    ParamSpec("camera_z_m", 0.0, "camera centre in base_link, z (m)", min=-10.0, max=10.0),
    ParamSpec("camera_roll_deg", 0.0, "camera turned from the contract mounting about "
              "base_link x (deg)", min=-360.0, max=360.0),
    ParamSpec("camera_pitch_deg", 0.0, "... about base_link y (deg)", min=-360.0, max=360.0),
    ParamSpec("camera_yaw_deg", 0.0, "... about base_link z (deg)", min=-360.0, max=360.0),
    ParamSpec("camera_info_grace", 5, "images without any CameraInfo before the warning",
              min=1, max=10000),
    ParamSpec("frame_id", "map", "frame of the published fix", read_only=True),
)


def _order(s: ImuSample | VioSample) -> tuple[int, int]:
    return (s.stamp_ns, 1 if isinstance(s, VioSample) else 0)


def locator_config(cfg: Mapping[str, Any], cov: CovarianceModel) -> LocatorConfig:
    """The pipeline's configuration from the node's parameters (and the calibration's
    pixel noise); raises IndoorlocError for a bad combination."""
    det = DetectorConfig(
        family=cfg["tag_family"], refine_window_modules=cfg["refine_window_modules"],
        refine_window_max_px=cfg["refine_window_max_px"],
        max_corrected_bits=cfg["max_corrected_bits"], min_perimeter_px=cfg["min_perimeter_px"],
        border_distance_px=cfg["border_distance_px"],
    )
    TagDetector(det)  # validates family and bit count now, not at the first frame
    return LocatorConfig(
        method=cfg["method"], heading_source=cfg["heading_source"], detector=det,
        resolve=ResolveConfig(
            sigma_px=cov.corner_sigma_px, sigma_fit_px=cov.corner_fit_sigma_px,
            sigma_tilt_rad=math.radians(cfg["tilt_sigma_deg"]),
            margin_chi2=cfg["ambiguity_margin_chi2"], max_mode_sigma=cfg["ambiguity_max_sigma"],
        ),
        mounting=Mounting.from_params(
            cfg["camera_x_m"], cfg["camera_y_m"], cfg["camera_z_m"], cfg["camera_roll_deg"],
            cfg["camera_pitch_deg"], cfg["camera_yaw_deg"],
        ),
        imu_yaw_offset_rad=math.radians(cfg["imu_yaw_offset_deg"]),
        pdr_yaw_offset_rad=math.radians(cfg["pdr_yaw_offset_deg"]),
        external_heading_sigma_rad=math.radians(cfg["heading_sigma_deg"]),
        heading_max_age_s=cfg["heading_max_age_s"],
        gravity_tau_s=cfg["gravity_tau_s"], gravity_max_gap_s=cfg["gravity_max_gap_s"],
        track_heading=cfg["track_heading"],
        tracker=TrackerConfig(
            gyro_noise_rad_per_sqrt_s=math.radians(cfg["track_gyro_noise_deg_per_sqrt_s"]),
            bias_sigma_rad_per_s=math.radians(cfg["track_gyro_bias_sigma_deg_per_s"]),
            bias_rw_rad_per_s_sqrt_s=math.radians(cfg["track_gyro_bias_rw_deg_per_s_sqrt_s"]),
            scale_sigma=cfg["track_gyro_scale_sigma"],
            vio_yaw_noise_rad_per_sqrt_s=math.radians(
                cfg["track_vio_yaw_noise_deg_per_sqrt_s"]),
            vio_timeout_s=cfg["track_vio_timeout_s"], max_age_s=cfg["track_max_age_s"],
            tag_bias_tau_s=cfg["track_tag_error_tau_s"],
            max_gap_s=cfg["gravity_max_gap_s"],
        ),
        min_distance_m=cfg["min_distance_m"], max_distance_m=cfg["max_distance_m"],
        max_sigma_m=cfg["max_sigma_m"],
    )


def build_locator(cfg: Mapping[str, Any]) -> MarkerLocator:
    """A MarkerLocator for the parameters; raises ParameterError naming what is wrong."""
    if cfg["min_distance_m"] >= cfg["max_distance_m"]:
        raise ParameterError("min_distance_m must be below max_distance_m")
    try:
        cov = CovarianceModel.load(cfg["covariance_file"] or None)
        net = DistanceNet.load(cfg["model_file"] or None) if cfg["method"] == "mlp" else None
        return MarkerLocator(locator_config(cfg, cov), net, cov)
    except ParameterError:
        raise
    except IndoorlocError as exc:
        raise ParameterError(f"marker_locator: {exc}") from None


class MarkerLocatorComponent(Component):
    name = "marker_locator"
    inputs = {
        COMPRESSED_TOPIC: "sensor_msgs/msg/CompressedImage",
        RAW_TOPIC: "sensor_msgs/msg/Image",
        INFO_TOPIC: "sensor_msgs/msg/CameraInfo",
        IMU_TOPIC: "sensor_msgs/msg/Imu",
        MARKERS_TOPIC: "visualization_msgs/msg/MarkerArray",
        PDR_TOPIC: "nav_msgs/msg/Odometry",
        VIO_TOPIC: "nav_msgs/msg/Odometry",
    }
    outputs = {FIX_TOPIC: "geometry_msgs/msg/PoseWithCovarianceStamped"}
    params = PARAMS

    def __init__(self, values: Mapping[str, Any] | None = None,
                 types: msgs.MsgTypes = msgs.ROSBAGS) -> None:
        super().__init__(values, types)
        self.locator = build_locator(self.config)
        self.assembler = FrameAssembler()
        self.has_table = False
        self._told: set[str] = set()
        self.last_fix: Any = None
        # IMU and VIO samples received, not yet applied (stamp order)
        self._imu: deque[ImuSample | VioSample] = deque()
        self._last_imu_ns: int | None = None
        self._last_vio_ns: int | None = None
        self._waiting: list[Frame] = []  # frames waiting for their IMU context

    # ---------------------------------------------------------------- helpers
    def notice_once(self, key: str, text: str) -> None:
        """Queue `text` for the user the first time `key` happens."""
        if key not in self._told:
            self._told.add(key)
            self.notice(text)

    def drop(self, key: str, text: str) -> None:
        """Count a dropped message (or frame) under `key`; tell the user once per key."""
        self.counters.bump(self.counters.dropped, key)
        self.notice_once(key, text)

    def start(self, now_ns: int) -> list[Output]:
        return []

    def reconfigure(self, changes: Mapping[str, Any], now_ns: int
                    ) -> Callable[[], list[Output]]:
        """A new parameter set builds a new pipeline (models loaded and checked before the
        change is accepted); the marker table, gravity filter and camera carry over."""
        specs = {s.name: s for s in self.params}
        unknown = sorted(set(changes) - set(specs))
        if unknown:
            raise ParameterError(f"unknown parameter(s): {', '.join(unknown)}")
        config = dict(self.config)
        config.update({k: specs[k].check(v) for k, v in changes.items()})
        new = build_locator(config)

        def commit() -> list[Output]:
            old = self.locator
            new.table = old.table
            new.gravity = old.gravity
            self.config, self.locator = config, new
            return []

        return commit

    # ---------------------------------------------------------------- messages
    def handle(self, topic: str, stamp_ns: int, msg: Any) -> list[Output]:
        self.counters.bump(self.counters.received, topic)
        outs: list[Output] = []
        try:
            if topic == IMU_TOPIC:
                s = imu_sample(msg, stamp_ns)
                if self._last_imu_ns is None or s.stamp_ns > self._last_imu_ns:
                    self._queue(s)
                    self._last_imu_ns = s.stamp_ns
                elif s.stamp_ns != self._last_imu_ns:  # late: keep the buffer in order
                    self._queue(s)
                return self._pump(stamp_ns)
            if topic == VIO_TOPIC:
                v = vio_sample(msg, stamp_ns)
                if v is None:
                    self.drop("bad_vio", f"{VIO_TOPIC}: message dropped: orientation not a "
                              "finite quaternion (counted as bad_vio)")
                    return []
                self._queue(v)
                self._last_vio_ns = max(self._last_vio_ns or v.stamp_ns, v.stamp_ns)
                return self._pump(stamp_ns)
            if topic == MARKERS_TOPIC:
                self._on_markers(msg)
                return []
            if topic == PDR_TOPIC:
                o = pose_orientation(msg)
                if o is not None:
                    self.locator.on_pdr(stamp_ns, o[0], o[1])
                return []
            if topic == INFO_TOPIC:
                self._wait(self.assembler.on_camera_info(stamp_ns, msg))
            elif topic in (COMPRESSED_TOPIC, RAW_TOPIC):
                self._on_image(topic, stamp_ns, msg)
            outs = self._pump(stamp_ns)
        except ImageError as exc:
            self.drop(exc.kind, f"{topic}: image dropped ({exc.kind}): {exc} "
                      "(counted; further ones are not reported)")
        except IndoorlocError as exc:
            self.drop(f"bad:{topic}", f"{topic}: message dropped: {exc}")
        except Exception as exc:  # a bug must not stop the offline run on one message
            self.drop(f"error:{topic}", f"{topic}: message dropped, {type(exc).__name__}: "
                      f"{exc}")
        return outs

    def _wait(self, frames: list[Frame]) -> None:
        for fr in frames:
            # detection needs no IMU context: done now, while the frame waits for it
            self._waiting.append(replace(fr, detections=tuple(
                self.locator.detector.detect(fr.gray))))
        self._waiting.sort(key=lambda f: f.stamp_ns)

    def _pump(self, now_ns: int) -> list[Output]:
        """Process the waiting frames whose IMU context is complete (module doc), applying
        the IMU samples in stamp order; apply the samples older than the lag window."""
        outs: list[Output] = []
        gap_ns = int(self.config["gravity_max_gap_s"] * 1e9)
        vio_ns = int(self.config["track_vio_timeout_s"] * 1e9)
        while self._waiting:
            fr = self._waiting[0]
            imu_past = self._last_imu_ns is not None and self._last_imu_ns >= fr.stamp_ns
            # with /vio/odom flowing, a frame also waits for a VIO pose at or after its
            # stamp: the tracker's rotation then is that of stamp order, live as offline
            vio_past = self._last_vio_ns is None or self._last_vio_ns >= fr.stamp_ns or \
                fr.stamp_ns - self._last_vio_ns > vio_ns
            if not ((imu_past and vio_past) or now_ns - fr.stamp_ns > gap_ns):
                break
            while self._imu and self._imu[0].stamp_ns <= fr.stamp_ns:
                self._apply(self._imu.popleft())
            self._waiting.pop(0)
            try:
                outs.extend(self._frames([fr]))
            except Exception as exc:  # one bad frame must not block the others
                self.drop("error:frame", f"frame dropped, {type(exc).__name__}: {exc}")
        horizon = (self._last_imu_ns or 0) - int(IMU_LAG_S * 1e9)
        if self._waiting:
            horizon = min(horizon, self._waiting[0].stamp_ns)
        while self._imu and self._imu[0].stamp_ns <= horizon:
            self._apply(self._imu.popleft())
        return outs

    def _queue(self, s: ImuSample | VioSample) -> None:
        """Hold a sample until it is applied, keeping the buffer in stamp order (an IMU
        sample before a VIO pose of the same stamp, whatever order they arrived in)."""
        if not self._imu or _order(s) >= _order(self._imu[-1]):
            self._imu.append(s)
        else:
            self._imu = deque(sorted([*self._imu, s], key=_order))

    def _apply(self, s: ImuSample | VioSample) -> None:
        if isinstance(s, VioSample):
            self.locator.on_vio(s)
        else:
            self.locator.on_imu(s)

    def _on_markers(self, msg: Any) -> None:
        specs, family, skipped = markers_from_array(msg)
        self.locator.set_markers(specs)
        self.has_table = True
        self.notice_once("table", f"marker table: {len(specs)} tags from {MARKERS_TOPIC}"
                         + (f" ({skipped} entries skipped)" if skipped else ""))
        want = self.config["tag_family"]
        if family is not None and family.lower() != want.lower():
            self.notice_once("family", f"the map's tags are {family!r} but tag_family is "
                             f"{want!r}: no tag of the map may be detected")

    def _on_image(self, topic: str, stamp_ns: int, msg: Any) -> None:
        if not self.has_table:
            self.drop("no_marker_table", f"no marker table on {MARKERS_TOPIC} yet: images are "
                      "not used (is map_server running with a map that has markers?)")
            return
        gray = gray_from_compressed(msg) if topic == COMPRESSED_TOPIC else gray_from_image(msg)
        held = self.assembler.pending is not None
        frames = self.assembler.on_image(stamp_ns, gray)
        if not frames:
            if held:
                self.counters.bump(self.counters.dropped, "no_camera_info")
            if self.assembler.waiting_images >= self.config["camera_info_grace"]:
                self.notice_once(
                    "no_camera_info",
                    f"no {INFO_TOPIC} received after {self.assembler.waiting_images} images: "
                    "fixes need the camera intrinsics; images are dropped until it arrives",
                )
        self._wait(frames)

    def _frames(self, frames: list[Frame]) -> list[Output]:
        outs: list[Output] = []
        for fr in frames:
            res = self.locator.process(fr.stamp_ns, fr.gray, fr.camera,
                                       detections=fr.detections)
            for tag_id in res.unknown_ids:
                self.counters.bump(self.counters.dropped, "unknown_id")
                self.notice_once(f"id{tag_id}", f"tag id {tag_id} is not in the marker table: "
                                 "ignored (counted as unknown_id)")
            for reason in res.refused.values():
                self.counters.bump(self.counters.dropped, f"no_fix:{reason}")
            fix = res.fixes.get(self.config["method"])
            if fix is None:
                continue
            self.last_fix = fix
            outs.append(Output(FIX_TOPIC, fix_message(fix, self.config["frame_id"],
                                                      self.types)))
            self.counters.bump(self.counters.emitted, FIX_TOPIC)
        return outs
