"""Camera-to-tag distance estimators and the distance network's file format.

Three estimators of the distance d from the camera centre to a tag's centre (metres):

1. `pinhole_distance`: d = f W / w on the tag's longest side, with W the tag's edge
   (`size_m`) and w the side's image length; computed in normalised image coordinates
   (x/z, y/z), so f = 1 and fx != fy or skew need no special case: d = W / w_n.
2. `DistanceNet` (the seed paper's network): a multilayer perceptron with 11 inputs (the
   four corners' image coordinates, the quad's area, the pinhole distance and the device
   orientation), 8 logistic hidden units and 1 linear output; `features` builds the inputs.
3. PnP resection (`resection.py`): d = |p_tag - p_camera| of the resolved camera pose.

The network's inputs are made scale-free so that one model serves any camera and any tag
size: corners and area in normalised image coordinates (pixels through K^-1, distortion
removed), the pinhole distance in tag edges (d_pin / W), and the orientation as the camera
pitch from gravity (rad, + up). The image of a tag of edge W at distance d is that of a tag
of edge 1 at d / W, so the network predicts a function of d / W. The output is either
d / W itself ("size_ratio", the paper's distance regression) or the log of the correction
factor d / d_pin ("pinhole_log_ratio"); `target` in the file says which.

File format (JSON; no pickle, so loading a model never executes code): see `DistanceNet`."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from indoorloc_core.fileio import atomic_write_text

from .errors import ModelError
from .jsonfile import load_json

FloatArray = NDArray[np.float64]

FEATURE_NAMES = (
    "x0", "y0", "x1", "y1", "x2", "y2", "x3", "y3",  # corners, normalised image coordinates
    "area",  # quad area, normalised image coordinates squared
    "pinhole_sizes",  # pinhole distance / tag edge
    "pitch_rad",  # camera pitch (optical axis above the horizontal) from gravity
)
N_FEATURES = len(FEATURE_NAMES)
TARGETS = ("size_ratio", "pinhole_log_ratio")
MODEL_FORMAT = "indoorloc.marker_distance_mlp"
MODEL_VERSION = 1
DEFAULT_MODEL = "default_mlp.json"


def quad_area(corners: FloatArray) -> float:
    """Area of a quadrilateral (4, 2) by the shoelace formula:
    A = 1/2 |sum_i (x_i y_{i+1} - x_{i+1} y_i)|."""
    x, y = corners[:, 0], corners[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)))


def longest_side(corners: FloatArray) -> float:
    """Length of the longest of the quad's four sides."""
    return float(np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1).max())


def pinhole_distance(corners_n: FloatArray, size_m: float) -> float:
    """d = W / w_n: the tag edge over the longest side in normalised image coordinates
    (= f W / w in pixels with f = fx = fy)."""
    return size_m / max(longest_side(corners_n), 1e-12)


def center_ray(corners_n: FloatArray) -> FloatArray:
    """Unit ray (camera frame) through the tag's centre. Perspective keeps lines straight
    but not midpoints, so the centre's image is where the diagonals cross, not the mean of
    the corners: solve c0 + s (c2 - c0) = c1 + t (c3 - c1)."""
    c0, c1, c2, c3 = corners_n
    a = np.column_stack([c2 - c0, c1 - c3])
    try:
        s = float(np.linalg.solve(a, c1 - c0)[0])
        c = c0 + s * (c2 - c0)
    except np.linalg.LinAlgError:
        c = corners_n.mean(axis=0)
    ray = np.array([c[0], c[1], 1.0])
    return ray / float(np.linalg.norm(ray))


def pitch_from_up(up_cam: FloatArray | None) -> float:
    """Camera pitch (rad, optical axis above the horizontal) from the up direction in
    camera coordinates: sin(pitch) = e_z . up. 0 when gravity is unknown."""
    if up_cam is None:
        return 0.0
    return math.asin(max(-1.0, min(1.0, float(up_cam[2]))))


def features(corners_n: FloatArray, size_m: float, pitch_rad: float) -> FloatArray:
    """The network's 11 inputs for one tag (see FEATURE_NAMES)."""
    out = np.empty(N_FEATURES)
    out[0:8] = corners_n.reshape(8)
    out[8] = quad_area(corners_n)
    out[9] = pinhole_distance(corners_n, size_m) / size_m
    out[10] = pitch_rad
    return out


def _array(data: dict[str, Any], key: str, shape: tuple[int, ...], where: str) -> FloatArray:
    if key not in data:
        raise ModelError(f"{where}: field '{key}' is missing")
    try:
        arr = np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise ModelError(f"{where}: field '{key}' is not numeric") from None
    if arr.shape != shape:
        raise ModelError(f"{where}: field '{key}' has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{where}: field '{key}' is not finite")
    return arr


@dataclass(frozen=True)
class DistanceNet:
    """The trained network with its input and output scaling.

    y = b2 + w2 . sigmoid(W1^T x_s + b1),  x_s = (x - x_mean) / x_scale,
    output = y_mean + y_scale y, then d = W output ("size_ratio") or
    d = d_pin exp(output) ("pinhole_log_ratio").

    JSON fields: format, version, target, features (names), hidden_activation
    ("logistic"), x_mean, x_scale (11), y_mean, y_scale, w1 (11 x H), b1 (H), w2 (H), b2,
    and `info` (free-form: training data, seeds, validation figures)."""

    target: str
    x_mean: FloatArray
    x_scale: FloatArray
    y_mean: float
    y_scale: float
    w1: FloatArray
    b1: FloatArray
    w2: FloatArray
    b2: float
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def hidden_units(self) -> int:
        return int(self.w1.shape[1])

    def raw(self, x: FloatArray) -> FloatArray:
        """Network output (unscaled target) for inputs (N, 11)."""
        xs = (np.asarray(x, dtype=np.float64).reshape(-1, N_FEATURES) - self.x_mean) / self.x_scale
        z = np.clip(xs @ self.w1 + self.b1, -60.0, 60.0)
        h = 1.0 / (1.0 + np.exp(-z))  # logistic hidden layer
        return np.asarray(self.y_mean + self.y_scale * (h @ self.w2 + self.b2))

    def distance(self, x: FloatArray, size_m: FloatArray | float) -> FloatArray:
        """Distances (m) for inputs (N, 11) of tags of edge `size_m`."""
        x2 = np.asarray(x, dtype=np.float64).reshape(-1, N_FEATURES)
        y = self.raw(x2)
        size = np.asarray(size_m, dtype=np.float64)
        if self.target == "size_ratio":
            return np.asarray(y * size)
        return np.asarray(x2[:, 9] * size * np.exp(np.clip(y, -3.0, 3.0)))

    def to_json(self) -> dict[str, Any]:
        return {
            "format": MODEL_FORMAT,
            "version": MODEL_VERSION,
            "target": self.target,
            "features": list(FEATURE_NAMES),
            "hidden_activation": "logistic",
            "x_mean": self.x_mean.tolist(),
            "x_scale": self.x_scale.tolist(),
            "y_mean": float(self.y_mean),
            "y_scale": float(self.y_scale),
            "w1": self.w1.tolist(),
            "b1": self.b1.tolist(),
            "w2": self.w2.tolist(),
            "b2": float(self.b2),
            "info": self.info,
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the model as JSON, atomically."""
        atomic_write_text(path, json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def from_json(cls, data: Any, where: str) -> DistanceNet:
        if not isinstance(data, dict):
            raise ModelError(f"{where}: not a JSON object")
        if data.get("format") != MODEL_FORMAT:
            raise ModelError(f"{where}: field 'format' is {data.get('format')!r}, expected "
                             f"{MODEL_FORMAT!r}")
        if data.get("version") != MODEL_VERSION:
            raise ModelError(f"{where}: unsupported version {data.get('version')!r}")
        if list(data.get("features", [])) != list(FEATURE_NAMES):
            raise ModelError(f"{where}: field 'features' must be {list(FEATURE_NAMES)}")
        if data.get("hidden_activation") != "logistic":
            raise ModelError(f"{where}: field 'hidden_activation' must be 'logistic'")
        target = data.get("target")
        if target not in TARGETS:
            raise ModelError(f"{where}: field 'target' must be one of {', '.join(TARGETS)}")
        w1 = np.asarray(data.get("w1", []), dtype=np.float64)
        if w1.ndim != 2 or w1.shape[0] != N_FEATURES or w1.shape[1] < 1:
            raise ModelError(f"{where}: field 'w1' must be {N_FEATURES} x H")
        h = int(w1.shape[1])
        scalars = {}
        for key in ("y_mean", "y_scale", "b2"):
            v = data.get(key)
            if not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                raise ModelError(f"{where}: field '{key}' must be a finite number")
            scalars[key] = float(v)
        x_scale = _array(data, "x_scale", (N_FEATURES,), where)
        if np.any(x_scale <= 0) or scalars["y_scale"] <= 0:
            raise ModelError(f"{where}: scales must be > 0")
        return cls(
            target=str(target),
            x_mean=_array(data, "x_mean", (N_FEATURES,), where),
            x_scale=x_scale,
            y_mean=scalars["y_mean"],
            y_scale=scalars["y_scale"],
            w1=_array(data, "w1", (N_FEATURES, h), where),
            b1=_array(data, "b1", (h,), where),
            w2=_array(data, "w2", (h,), where),
            b2=scalars["b2"],
            info=dict(data.get("info") or {}),
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None) -> DistanceNet:
        """Load a model file; None or "" loads the packaged default model."""
        data, where = load_json(path, DEFAULT_MODEL, "model")
        return cls.from_json(data, where)
