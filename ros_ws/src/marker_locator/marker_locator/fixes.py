"""From per-tag distances to one position fix with a covariance, and the covariance model.

A sighting of tag i gives the camera centre
    p_i = c_i - d_i R_map_cam r_i
with c_i the tag's centre (marker table), d_i the estimated distance, r_i the unit ray
through the tag's centre in the camera frame (image point where the diagonals cross) and
R_map_cam = Rz(yaw) R0(gravity) the camera's rotation. Its error has four parts:

- along the line of sight, the distance error: sigma_r(d, theta) of the estimator
  (calibrated on simulated frames, `CovarianceModel.radial_sigma`);
- across it, the bearing error of the centre's image: d sigma_b, sigma_b = sigma_px / f;
- vertically, the tilt error of the gravity estimate: d sigma_tilt;
- horizontally across it, the lateral error that remains once the heading error is known,
  sigma_lat(d) = l0 + l1 d (`CovarianceModel.lateral_sigma`, calibrated on walks: the
  ray's horizontal direction also carries the gravity and camera-pitch errors, which the
  image's bearing sigma does not);
- the heading error sigma_yaw, shared by all tags of a frame: dp_i/dyaw = e_z x (p_i - c_i).

Several tags are combined by their information (independent parts),
    p = (sum W_i)^-1 sum W_i p_i,  W_i = S_i^-1,
and the shared heading error is added back through the combined Jacobian
    J = (sum W_i)^-1 sum W_i J_i,  S = (sum W_i)^-1 + J sigma_yaw^2 J^T,
so many tags do not shrink the heading part. The PnP estimator's covariance is that of the
resection itself (`resection.refine`), scaled by a calibrated factor."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from indoorloc_core.fileio import atomic_write_text

from .errors import ModelError
from .jsonfile import load_json

FloatArray = NDArray[np.float64]
METHODS = ("pinhole", "mlp", "pnp")
RADIAL_METHODS = ("pinhole", "mlp")  # PnP fixes carry the resection's own covariance
COV_FORMAT = "indoorloc.marker_covariance"
COV_VERSION = 1
DEFAULT_COVARIANCE = "covariance.json"
Z_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class CovarianceModel:
    """The calibrated error model (docs/marker_locator.md, "Covariance").

    radial[method] = (c0, c1, c2, k): sigma_r = (c0 + c1 d + c2 d^2) (1 + k (1/cos(theta) - 1))
    for the distance estimators pinhole and mlp (PnP fixes carry the resection's own),
    theta the viewing angle from the tag's normal (capped at 80 deg). pose_scale multiplies
    the PnP covariance's standard deviations and yaw_scale the standard deviation of the
    heading taken from the tags (`tag_yaw_sigma`: with a floor near head-on).
    bearing_sigma_px is the image
    noise of a tag's centre, floor_m a floor on every position standard deviation.
    tag_yaw_corr is the share of a tag heading's error variance that successive views of
    the same tags share (the correlation of their normalised errors; the heading tracker
    models it as a slowly varying state). corner_sigma_px (random + systematic corner
    error) whitens the resection's residuals
    for its covariance, corner_fit_sigma_px (the random part the residuals show) for its
    ambiguity decisions (`resection.ResolveConfig`). lateral = (l0, l1): the horizontal
    error across the line of sight left once the heading error is known,
    sigma_lat = l0 + l1 d (optional in files; (0, 0) in files written before it)."""

    radial: dict[str, tuple[float, float, float, float]] = field(default_factory=lambda: {
        "pinhole": (0.02, 0.0, 0.02, 0.5),
        "mlp": (0.02, 0.0, 0.006, 0.5),
    })
    pose_scale: float = 1.0
    yaw_scale: float = 1.0
    bearing_sigma_px: float = 0.3
    floor_m: float = 0.02
    corner_sigma_px: float = 0.35
    corner_fit_sigma_px: float = 0.12
    frontal_angle_deg: float = 15.0
    frontal_yaw_sigma_deg: float = 5.0
    info: dict[str, Any] = field(default_factory=dict)
    tag_yaw_corr: float = 0.5
    lateral: tuple[float, float] = (0.0, 0.0)

    def tag_yaw_sigma(self, sigma_lm_rad: float, theta_rad: float) -> float:
        """Sigma of the heading taken from the tags: the resection's own, scaled, and no
        less than `frontal_yaw_sigma_deg` for views within `frontal_angle_deg` of head-on.
        Near head-on the viewing angle shows only as a second-order foreshortening, the
        cost is flat-bottomed and its curvature (J^T J) promises far more than it holds
        (measured: 5 deg RMS below 10 deg off-normal at 4-7 m, against 1 deg above 20)."""
        s = sigma_lm_rad * self.yaw_scale
        if abs(theta_rad) < math.radians(self.frontal_angle_deg):
            s = max(s, math.radians(self.frontal_yaw_sigma_deg))
        return s

    def radial_sigma(self, method: str, d_m: float, theta_rad: float) -> float:
        c0, c1, c2, k = self.radial[method]
        sec = 1.0 / max(math.cos(min(abs(theta_rad), math.radians(80.0))), 1e-3)
        return max(self.floor_m, (c0 + c1 * d_m + c2 * d_m * d_m) * (1.0 + k * (sec - 1.0)))

    def lateral_sigma(self, d_m: float) -> float:
        """Sigma (m) of the horizontal error across the line of sight at distance `d_m`
        left once the heading error is known: l0 + l1 d."""
        return self.lateral[0] + self.lateral[1] * d_m

    def to_json(self) -> dict[str, Any]:
        return {
            "format": COV_FORMAT,
            "version": COV_VERSION,
            "radial": {m: list(self.radial[m]) for m in RADIAL_METHODS},
            "pose_scale": self.pose_scale,
            "yaw_scale": self.yaw_scale,
            "bearing_sigma_px": self.bearing_sigma_px,
            "floor_m": self.floor_m,
            "corner_sigma_px": self.corner_sigma_px,
            "corner_fit_sigma_px": self.corner_fit_sigma_px,
            "frontal_angle_deg": self.frontal_angle_deg,
            "frontal_yaw_sigma_deg": self.frontal_yaw_sigma_deg,
            "tag_yaw_corr": self.tag_yaw_corr,
            "lateral": list(self.lateral),
            "info": self.info,
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        atomic_write_text(path, json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def from_json(cls, data: Any, where: str) -> CovarianceModel:
        if not isinstance(data, dict) or data.get("format") != COV_FORMAT:
            raise ModelError(f"{where}: not a {COV_FORMAT} file")
        if data.get("version") != COV_VERSION:
            raise ModelError(f"{where}: unsupported version {data.get('version')!r}")
        radial_in = data.get("radial")
        if not isinstance(radial_in, dict):
            raise ModelError(f"{where}: field 'radial' must be an object")
        radial: dict[str, tuple[float, float, float, float]] = {}
        for m in RADIAL_METHODS:
            v = radial_in.get(m)
            try:
                arr = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError):
                arr = np.zeros(0)
            if arr.shape != (4,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ModelError(f"{where}: field 'radial.{m}' must be 4 numbers >= 0")
            radial[m] = (float(arr[0]), float(arr[1]), float(arr[2]), float(arr[3]))
        vals = {}
        for key in ("pose_scale", "yaw_scale", "bearing_sigma_px", "floor_m",
                    "corner_sigma_px", "corner_fit_sigma_px", "frontal_angle_deg",
                    "frontal_yaw_sigma_deg"):
            v = data.get(key)
            if not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ModelError(f"{where}: field '{key}' must be a number > 0")
            vals[key] = float(v)
        corr = data.get("tag_yaw_corr", cls.tag_yaw_corr)  # optional: older files lack it
        if not isinstance(corr, (int, float)) or not (0.0 <= corr < 1.0):
            raise ModelError(f"{where}: field 'tag_yaw_corr' must be a number in [0, 1)")
        try:  # optional: older files lack it
            lat = np.asarray(data.get("lateral", cls.lateral), dtype=np.float64)
        except (TypeError, ValueError):
            lat = np.zeros(0)
        if lat.shape != (2,) or not np.all(np.isfinite(lat)) or np.any(lat < 0):
            raise ModelError(f"{where}: field 'lateral' must be 2 numbers >= 0")
        return cls(radial, vals["pose_scale"], vals["yaw_scale"], vals["bearing_sigma_px"],
                   vals["floor_m"], vals["corner_sigma_px"], vals["corner_fit_sigma_px"],
                   vals["frontal_angle_deg"], vals["frontal_yaw_sigma_deg"],
                   dict(data.get("info") or {}), float(corr), (float(lat[0]), float(lat[1])))

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None) -> CovarianceModel:
        """Load a calibration file; None or "" loads the packaged default."""
        data, where = load_json(path, DEFAULT_COVARIANCE, "calibration")
        return cls.from_json(data, where)


@dataclass(frozen=True)
class Sighting:
    """One tag's contribution: the camera position it implies and its error parts."""

    tag_id: int
    p_cam: FloatArray  # camera centre in map
    center: FloatArray  # the tag's centre in map
    distance_m: float
    theta_rad: float  # viewing angle from the tag's normal
    cov_indep: FloatArray  # 3x3: distance, bearing and tilt parts
    j_yaw: FloatArray  # 3: dp/dyaw (shared heading error)


def viewing_angle(p_cam: FloatArray, center: FloatArray, normal: FloatArray) -> float:
    """Angle (rad) between the tag's outward normal and the direction tag -> camera."""
    v = p_cam - center
    n = float(np.linalg.norm(v))
    if n <= 0.0:
        return 0.0
    return math.acos(max(-1.0, min(1.0, float(v @ normal) / n)))


def sighting(
    tag_id: int, center: FloatArray, normal: FloatArray, distance_m: float, ray_cam: FloatArray,
    r_map_cam: FloatArray, sigma_r_fn: Any, sigma_bearing_rad: float, sigma_tilt_rad: float,
    sigma_lateral_m: float = 0.0,
) -> Sighting:
    """The camera position implied by one tag, p = c - d R r, and its error parts;
    `sigma_r_fn(d, theta)` is the estimator's radial standard deviation, `sigma_lateral_m`
    the horizontal one across the line of sight (`CovarianceModel.lateral_sigma`)."""
    ray_map = r_map_cam @ ray_cam
    p = center - distance_m * ray_map
    theta = viewing_angle(p, center, normal)
    sr = float(sigma_r_fn(distance_m, theta))
    e_r = -ray_map  # unit, tag -> camera
    perp = np.eye(3) - np.outer(e_r, e_r)
    e_v = Z_UP - float(Z_UP @ e_r) * e_r
    nv = float(np.linalg.norm(e_v))
    e_v = e_v / nv if nv > 1e-9 else np.zeros(3)
    cov = (sr * sr) * np.outer(e_r, e_r) + (distance_m * sigma_bearing_rad) ** 2 * perp
    cov += (distance_m * sigma_tilt_rad) ** 2 * np.outer(e_v, e_v)
    e_h = np.cross(Z_UP, e_r)  # horizontal, across the line of sight
    nh = float(np.linalg.norm(e_h))
    if nh > 1e-9 and sigma_lateral_m > 0.0:
        cov += sigma_lateral_m ** 2 * np.outer(e_h / nh, e_h / nh)
    j_yaw = np.cross(Z_UP, p - center)  # rotating the camera's yaw swings p about the tag
    return Sighting(tag_id, p, center, distance_m, theta, cov, j_yaw)


def combine(sightings: Sequence[Sighting], sigma_yaw_rad: float
            ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(p, cov_p (3x3), cov_p_yaw (3)) of the information-weighted combination (module
    doc); the shared heading error enters once, with cov(p, yaw) = J sigma_yaw^2."""
    info = np.zeros((3, 3))
    acc = np.zeros(3)
    jacc = np.zeros(3)
    for s in sightings:
        w = np.linalg.inv(s.cov_indep)
        info += w
        acc += w @ s.p_cam
        jacc += w @ s.j_yaw
    cov_i = np.linalg.inv(info)
    p = cov_i @ acc
    j = cov_i @ jacc
    var_yaw = sigma_yaw_rad * sigma_yaw_rad
    cov = cov_i + var_yaw * np.outer(j, j)
    return p, 0.5 * (cov + cov.T), j * var_yaw
