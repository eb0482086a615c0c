"""Labelled training samples for the distance network: `./indoorloc marker samples`.

A sample is one detected tag of the marker table in one frame: the network's inputs
(corners, area, pinhole distance, orientation; `estimators.features`) and the true
camera-to-tag distance. Two sources:

- a recording with ground truth (`samples_from_bag`): the simulator's or any recording
  made to the contract with `/ground_truth/pose` (base_link in map). The true camera
  centre is p_cam = p_base + R_map_base t_base_cam (the camera mounting), and the true
  distance |c_tag - p_cam| with c_tag from the marker table. Truth is interpolated
  linearly to each image stamp between the two bracketing poses (at most
  `max_truth_gap_s` apart);
- a folder of photos with a labels CSV (`samples_from_photos`): the procedure for a real
  camera, ~200 photos with tape-measured distances (docs/marker_locator.md, "Training a
  model for a new camera").

CSV columns (`SAMPLE_FIELDS`): source, stamp_ns, tag_id, size_m, x0..y3 (corners in
normalised image coordinates), area, pinhole_m, pitch_rad, true_distance_m,
true_angle_deg (the viewing angle from the tag's normal; empty when unknown)."""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from indoorloc_core import bagio
from indoorloc_core.errors import IndoorlocError
from indoorloc_core.fileio import atomic_write_text
from indoorloc_core.geometry import rotmat_from_quat
from indoorloc_core.mapsrc import MarkerSpec
from indoorloc_core.msgs import stamp_to_ns

from .attitude import imu_sample, vio_sample
from .errors import ImageError, SamplesError
from .estimators import FEATURE_NAMES, N_FEATURES
from .frames import Frame, FrameAssembler
from .images import CameraModel, decode_compressed, gray_from_compressed, gray_from_image
from .locator import FrameResult, MarkerLocator

FloatArray = NDArray[np.float64]
SAMPLE_FIELDS = ("source", "stamp_ns", "tag_id", "size_m", *FEATURE_NAMES[:9], "pinhole_m",
                 "pitch_rad", "true_distance_m", "true_angle_deg")
IMAGE_TOPIC = "/camera/image/compressed"
RAW_IMAGE_TOPIC = "/camera/image"
INFO_TOPIC = "/camera/camera_info"
IMU_TOPIC = "/imu/data"
VIO_TOPIC = "/vio/odom"
TRUTH_TOPIC = "/ground_truth/pose"


@dataclass(frozen=True)
class Sample:
    """One labelled tag sighting."""

    source: str
    stamp_ns: int
    tag_id: int
    size_m: float
    features: FloatArray  # the 11 network inputs (pinhole in tag edges)
    true_distance_m: float
    true_angle_deg: float | None

    @property
    def pinhole_m(self) -> float:
        return float(self.features[9] * self.size_m)


class Truth:
    """Ground-truth base_link poses, interpolated to any stamp."""

    def __init__(self, stamps_ns: NDArray[np.int64], pos: FloatArray, quat: FloatArray,
                 max_gap_s: float = 0.2) -> None:
        order = np.argsort(stamps_ns, kind="stable")
        self.t = stamps_ns[order]
        self.pos = pos[order]
        self.quat = quat[order]
        self.max_gap_ns = int(max_gap_s * 1e9)

    @classmethod
    def from_bag(cls, bag: str | os.PathLike[str], max_gap_s: float = 0.2) -> Truth:
        t, p, q = [], [], []
        for m in bagio.iter_messages(bag, {TRUTH_TOPIC}):
            pose = m.msg.pose
            t.append(stamp_to_ns(m.msg.header.stamp))
            p.append([pose.position.x, pose.position.y, pose.position.z])
            o = pose.orientation
            q.append([o.x, o.y, o.z, o.w])
        if not t:
            raise SamplesError(f"{bag}: no {TRUTH_TOPIC} messages: samples need ground truth")
        return cls(np.asarray(t, np.int64), np.asarray(p, float), np.asarray(q, float), max_gap_s)

    def at(self, stamp_ns: int) -> tuple[FloatArray, FloatArray] | None:
        """(position, R_map_base) at `stamp_ns`, or None outside the recorded truth."""
        i = int(np.searchsorted(self.t, stamp_ns))
        if i < len(self.t) and self.t[i] == stamp_ns:
            return self.pos[i], rotmat_from_quat(self.quat[i])
        if i == 0 or i == len(self.t) or self.t[i] - self.t[i - 1] > self.max_gap_ns:
            return None
        f = (stamp_ns - self.t[i - 1]) / (self.t[i] - self.t[i - 1])
        pos = (1 - f) * self.pos[i - 1] + f * self.pos[i]
        q0, q1 = self.quat[i - 1], self.quat[i]
        if float(q0 @ q1) < 0:
            q1 = -q1
        q = (1 - f) * q0 + f * q1  # normalised lerp: the poses are close
        return pos, rotmat_from_quat(q / np.linalg.norm(q))


def replay(
    bag: str | os.PathLike[str], locator: MarkerLocator,
    on_frame: Callable[[Frame, FrameResult], None], methods: Sequence[str] | None = None,
    notice: Callable[[str], None] | None = None, vio: bool = True,
) -> dict[str, int]:
    """Drive `locator` over a recording's images, camera info, IMU and (with `vio`) VIO
    odometry in stamp order (as the component does); call `on_frame` for every processed
    frame. Bad images are skipped and counted by kind; returns those counts."""
    assembler = FrameAssembler()
    drops: dict[str, int] = {}
    wanted = {IMAGE_TOPIC, RAW_IMAGE_TOPIC, INFO_TOPIC, IMU_TOPIC}
    if vio:
        wanted.add(VIO_TOPIC)
    for m in bagio.iter_messages(bag, wanted):
        frames: list[Frame] = []
        try:
            if m.topic == IMU_TOPIC:
                locator.on_imu(imu_sample(m.msg, stamp_to_ns(m.msg.header.stamp)))
                continue
            if m.topic == VIO_TOPIC:
                v = vio_sample(m.msg, stamp_to_ns(m.msg.header.stamp))
                if v is not None:
                    locator.on_vio(v)
                else:
                    drops["bad_vio"] = drops.get("bad_vio", 0) + 1
                continue
            stamp = stamp_to_ns(m.msg.header.stamp)
            if m.topic == INFO_TOPIC:
                frames = assembler.on_camera_info(stamp, m.msg)
            else:
                gray = gray_from_compressed(m.msg) if m.topic == IMAGE_TOPIC else \
                    gray_from_image(m.msg)
                frames = assembler.on_image(stamp, gray)
        except ImageError as exc:
            drops[exc.kind] = drops.get(exc.kind, 0) + 1
            if notice is not None and drops[exc.kind] == 1:
                notice(f"{m.topic}: image dropped: {exc}")
            continue
        except IndoorlocError as exc:
            drops["bad_camera_info"] = drops.get("bad_camera_info", 0) + 1
            if notice is not None and drops["bad_camera_info"] == 1:
                notice(f"{m.topic}: {exc}")
            continue
        for fr in frames:
            on_frame(fr, locator.process(fr.stamp_ns, fr.gray, fr.camera, methods))
    return drops


def _angle_deg(spec: MarkerSpec, p_cam: FloatArray) -> float:
    v = p_cam - np.array([spec.x, spec.y, spec.z])
    return math.degrees(math.acos(max(-1.0, min(1.0, float(v @ spec.normal)
                                                 / float(np.linalg.norm(v))))))


def samples_from_bag(bag: str | os.PathLike[str], locator: MarkerLocator,
                     source: str | None = None) -> list[Sample]:
    """Samples of every tag of `locator`'s table detected in the recording (module doc)."""
    truth = Truth.from_bag(bag)
    mnt = locator.config.mounting
    name = source if source is not None else Path(bag).resolve().parent.name
    out: list[Sample] = []

    def on_frame(fr: Frame, res: FrameResult) -> None:
        pose = truth.at(fr.stamp_ns)
        if pose is None:
            return
        p_base, r_mb = pose
        p_cam = p_base + r_mb @ mnt.t_base_cam  # the true camera centre
        for t in res.tags:
            c = np.array([t.spec.x, t.spec.y, t.spec.z])
            out.append(Sample(name, fr.stamp_ns, t.spec.id, t.spec.size_m, t.features,
                              float(np.linalg.norm(c - p_cam)), _angle_deg(t.spec, p_cam)))

    replay(bag, locator, on_frame, methods=())
    return out


def load_camera_yaml(path: str | os.PathLike[str]) -> CameraModel:
    """A camera calibration in the ROS `camera_calibration` YAML format (image_width,
    image_height, camera_matrix.data, distortion_model, distortion_coefficients.data)."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise SamplesError(f"{p}: camera calibration file not found")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
        k = np.asarray(data["camera_matrix"]["data"], dtype=np.float64).reshape(3, 3)
        d = np.asarray(data.get("distortion_coefficients", {}).get("data", [0.0] * 5),
                       dtype=np.float64)
        w, h = int(data["image_width"]), int(data["image_height"])
        model = str(data.get("distortion_model", "plumb_bob"))
    except (yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise SamplesError(f"{p}: not a camera calibration YAML ({type(exc).__name__}: "
                           f"{exc})") from None
    if not (np.all(np.isfinite(k)) and k[0, 0] > 0 and k[1, 1] > 0):
        raise SamplesError(f"{p}: camera_matrix is not a calibrated pinhole matrix")
    return CameraModel(w, h, k, d, model)


def samples_from_photos(
    photos_dir: str | os.PathLike[str], labels_csv: str | os.PathLike[str],
    camera: CameraModel, locator: MarkerLocator,
) -> list[Sample]:
    """Samples from photos of tags at measured distances (a real camera's training set).

    `labels_csv` has the header `file,tag_id,distance_m` and optionally `pitch_deg` (the
    phone's pitch, + up, from its orientation sensor; 0 when missing) and `angle_deg` (the
    viewing angle, for the record). `distance_m` is camera to tag centre. The tag's size
    comes from `locator`'s marker table."""
    root = Path(photos_dir)
    lp = Path(labels_csv)
    if not lp.is_file():
        raise SamplesError(f"{lp}: labels file not found")
    with lp.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        fields = set(reader.fieldnames or [])
        if not {"file", "tag_id", "distance_m"} <= fields:
            raise SamplesError(f"{lp}:1: header must contain file,tag_id,distance_m")
        rows = list(enumerate(reader, start=2))
    out: list[Sample] = []
    for line, row in rows:
        try:
            tag_id = int(row["tag_id"])
            dist = float(row["distance_m"])
            pitch = math.radians(float(row["pitch_deg"])) if row.get("pitch_deg") else 0.0
            angle = float(row["angle_deg"]) if row.get("angle_deg") else None
        except (TypeError, ValueError):
            raise SamplesError(f"{lp}:{line}: tag_id, distance_m, pitch_deg, angle_deg must "
                               "be numbers") from None
        if not (math.isfinite(dist) and dist > 0):
            raise SamplesError(f"{lp}:{line}: distance_m must be > 0")
        spec = locator.table.get(tag_id)
        if spec is None:
            raise SamplesError(f"{lp}:{line}: tag {tag_id} is not in the marker table")
        img_path = root / str(row["file"])
        try:
            gray = decode_compressed(img_path.read_bytes(), img_path.suffix)
        except (OSError, ImageError) as exc:
            raise SamplesError(f"{lp}:{line}: {img_path}: {exc}") from None
        cam = camera if (gray.shape[1], gray.shape[0]) == (camera.width, camera.height) \
            else camera.scaled_to(gray.shape[1], gray.shape[0])
        # the photo's pitch stands in for the gravity the IMU would give
        up_cam = np.array([0.0, -math.cos(pitch), math.sin(pitch)])
        tags, _ = locator.estimate_tags(gray, cam, up_cam, want_net=False)
        hit = [t for t in tags if t.spec.id == tag_id]
        if not hit:
            continue  # not detected: no sample
        t = hit[0]
        out.append(Sample(img_path.name, line, tag_id, spec.size_m, t.features, dist, angle))
    return out


def _fmt(v: float) -> str:
    return f"{v:.9g}"


def write_samples(path: str | os.PathLike[str], samples: Sequence[Sample]) -> None:
    """Write samples as CSV (SAMPLE_FIELDS), atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SAMPLE_FIELDS)
    for s in samples:
        f = s.features
        w.writerow([s.source, s.stamp_ns, s.tag_id, _fmt(s.size_m), *(_fmt(v) for v in f[:9]),
                    _fmt(s.pinhole_m), _fmt(f[10]), _fmt(s.true_distance_m),
                    "" if s.true_angle_deg is None else f"{s.true_angle_deg:.3f}"])
    atomic_write_text(path, buf.getvalue())


def read_samples(paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]
                 ) -> list[Sample]:
    """Read one or more samples CSVs; raises SamplesError naming the file, line and field."""
    plist = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    out: list[Sample] = []
    for path in plist:
        out.extend(_read_one(Path(path)))
    return out


def _read_one(p: Path) -> Iterator[Sample]:
    if not p.is_file():
        raise SamplesError(f"{p}: samples file not found")
    with p.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        if tuple(reader.fieldnames or ()) != SAMPLE_FIELDS:
            raise SamplesError(f"{p}:1: header must be {','.join(SAMPLE_FIELDS)}")
        for row in reader:
            line = reader.line_num
            vals: dict[str, float] = {}
            for key in SAMPLE_FIELDS[3:-1]:
                try:
                    vals[key] = float(row[key])
                except (TypeError, ValueError):
                    raise SamplesError(f"{p}:{line}: field '{key}' is not a number: "
                                       f"{row.get(key)!r}") from None
                if not math.isfinite(vals[key]):
                    raise SamplesError(f"{p}:{line}: field '{key}' is not finite")
            if vals["size_m"] <= 0 or vals["true_distance_m"] <= 0:
                raise SamplesError(f"{p}:{line}: size_m and true_distance_m must be > 0")
            try:
                stamp, tag_id = int(row["stamp_ns"]), int(row["tag_id"])
            except (TypeError, ValueError):
                raise SamplesError(f"{p}:{line}: stamp_ns and tag_id must be integers") from None
            ang = row.get("true_angle_deg") or ""
            feats = np.empty(N_FEATURES)
            feats[0:9] = [vals[k] for k in FEATURE_NAMES[:9]]
            feats[9] = vals["pinhole_m"] / vals["size_m"]
            feats[10] = vals["pitch_rad"]
            yield Sample(str(row["source"]), stamp, tag_id, vals["size_m"], feats,
                         vals["true_distance_m"], float(ang) if ang.strip() else None)

