"""The three distance estimators against the true distance; the network's file format."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from marker_locator.detection import TagDetector
from marker_locator.errors import ModelError
from marker_locator.estimators import (
    N_FEATURES,
    DistanceNet,
    center_ray,
    features,
    pinhole_distance,
    quad_area,
)
from marker_locator.images import CameraModel
from marker_locator.resection import TagObservation, resolve


def _project(pts: np.ndarray, r: np.ndarray, t: np.ndarray, k: np.ndarray) -> np.ndarray:
    xc = (pts - t) @ r
    return np.column_stack([k[0, 0] * xc[:, 0] / xc[:, 2] + k[0, 2],
                            k[1, 1] * xc[:, 1] / xc[:, 2] + k[1, 2]])


def test_pinhole_is_exact_head_on(markers: list[Any], pose_of: Callable[..., Any],
                                  k: np.ndarray) -> None:
    """Head-on, on the optical axis, d = f W / w holds exactly; the area and the centre
    ray follow the geometry."""
    spec = markers[0]
    r, t = pose_of(spec, 5.0, 0.0, dz_m=0.0)
    cam = CameraModel(640, 480, k)
    cn = cam.normalized(_project(spec.corners_map(), r, t, k))
    assert pinhole_distance(cn, spec.size_m) == pytest.approx(5.0, rel=1e-9)
    assert quad_area(cn) == pytest.approx((spec.size_m / 5.0) ** 2, rel=1e-9)
    assert np.allclose(center_ray(cn), [0.0, 0.0, 1.0], atol=1e-12)


def test_center_ray_is_the_diagonals_crossing(markers: list[Any], pose_of: Callable[..., Any],
                                              k: np.ndarray) -> None:
    """Under perspective the tag centre's image is where the diagonals cross."""
    spec = markers[0]
    r, t = pose_of(spec, 2.0, 60.0, dz_m=-0.4)
    cam = CameraModel(640, 480, k)
    cn = cam.normalized(_project(spec.corners_map(), r, t, k))
    c = np.array([spec.x, spec.y, spec.z])
    truth = r.T @ (c - t)
    assert np.allclose(center_ray(cn), truth / np.linalg.norm(truth), atol=1e-9)
    assert not np.allclose(center_ray(cn), np.append(cn.mean(axis=0), 1.0)
                           / np.linalg.norm(np.append(cn.mean(axis=0), 1.0)), atol=1e-4)


@pytest.mark.parametrize("dist,angle", [(2.0, 10.0), (4.0, 40.0), (6.0, 20.0)])
def test_estimators_against_true_distance(render: Callable[..., Any], markers: list[Any],
                                          k: np.ndarray, dist: float, angle: float) -> None:
    spec = markers[0]
    net = DistanceNet.load()
    det = TagDetector()
    cam = CameraModel(640, 480, k)
    err: dict[str, list[float]] = {"pinhole": [], "mlp": [], "pnp": []}
    for seed in range(4):
        view = render(spec, dist, angle, roll_deg=5.0, seed=seed)
        hits = [d for d in det.detect(view.gray) if d.tag_id == spec.id]
        assert hits
        c = np.array([spec.x, spec.y, spec.z])
        d_true = float(np.linalg.norm(c - view.t_map_cam))
        cn = cam.normalized(hits[0].corners)
        up = view.r_map_cam.T @ np.array([0.0, 0.0, 1.0])
        pitch = math.asin(up[2])
        err["pinhole"].append(pinhole_distance(cn, spec.size_m) - d_true)
        err["mlp"].append(float(net.distance(features(cn, spec.size_m, pitch),
                                             spec.size_m)[0]) - d_true)
        res = resolve([TagObservation(spec, cam.undistort(hits[0].corners))], k, up)
        # the distance is the same in both resection poses, even when the pose itself is
        # ambiguous (the two differ in the side the camera is on, not in its distance)
        assert res.candidates
        d_pnp = [float(np.linalg.norm(c - q.p_map_cam)) for q in res.candidates]
        assert max(d_pnp) - min(d_pnp) < 0.02 * dist
        err["pnp"].append(d_pnp[0] - d_true)
    rmse = {m: math.sqrt(float(np.mean(np.square(e)))) for m, e in err.items()}
    # pinhole: the longest side is the nearest edge and the depth, not the distance, so it
    # is biased short by up to ~10 %; the network learns that; PnP a few centimetres
    assert rmse["pinhole"] < 0.12 * dist
    assert rmse["mlp"] < 0.03 * dist + 0.05
    assert rmse["pnp"] < 0.04 * dist + 0.05
    assert rmse["mlp"] < rmse["pinhole"]


def _tiny_net(tmp_path: Path) -> tuple[DistanceNet, Any, np.ndarray]:
    from sklearn.neural_network import MLPRegressor

    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, N_FEATURES))
    y = np.tanh(x[:, 0]) + 0.5 * x[:, 9]
    mlp = MLPRegressor(hidden_layer_sizes=(8,), activation="logistic", solver="sgd",
                       momentum=0.2, learning_rate_init=0.05, max_iter=50, random_state=0)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mlp.fit(x, y)
    net = DistanceNet("size_ratio", np.zeros(N_FEATURES), np.ones(N_FEATURES), 0.0, 1.0,
                      mlp.coefs_[0], mlp.intercepts_[0], mlp.coefs_[1].reshape(-1),
                      float(mlp.intercepts_[1][0]))
    return net, mlp, x


def test_network_matches_sklearn_and_round_trips(tmp_path: Path) -> None:
    net, mlp, x = _tiny_net(tmp_path)
    assert np.allclose(net.raw(x), mlp.predict(x), atol=1e-12)
    path = tmp_path / "m.json"
    net.save(path)
    back = DistanceNet.load(path)
    assert np.allclose(back.raw(x), mlp.predict(x), atol=1e-12)
    assert back.hidden_units == 8


def test_bad_model_files(tmp_path: Path) -> None:
    net, _, _ = _tiny_net(tmp_path)
    good = net.to_json()
    cases = {
        "missing.json": None,
        "notjson.json": "{not json",
        "format.json": {**good, "format": "pickle"},
        "shape.json": {**good, "x_mean": [0.0] * 3},
        "nan.json": {**good, "b2": float("nan")},
        "target.json": {**good, "target": "whatever"},
    }
    for name, data in cases.items():
        p = tmp_path / name
        if data is not None:
            p.write_text(data if isinstance(data, str) else json.dumps(data))
        with pytest.raises(ModelError, match=name.split(".")[0] if name == "x" else str(p)):
            DistanceNet.load(p)


def test_packaged_default_model_loads() -> None:
    net = DistanceNet.load()
    assert net.hidden_units == 8 and net.w1.shape == (N_FEATURES, 8)
    assert net.info.get("trainer") == "sklearn.neural_network.MLPRegressor"


def test_default_model_calibrates_on_the_walks_the_packaged_calibration_used() -> None:
    """`marker default-model` rebuilds models/covariance.json from CALIBRATION_WALKS: the
    simulator's tuning walks (office and corridor_loop seeds 0-2) the packaged file records,
    not the network's training data (seeds 101-103)."""
    import re

    from marker_locator import default_model
    from marker_locator.fixes import CovarianceModel

    packaged = CovarianceModel.load().info["bags"]
    walks = {(m.group(1), int(m.group(2)))
             for m in (re.search(r"(office|corridor_loop)_s?(\d+)/input$", b) for b in packaged)
             if m}
    assert len(walks) == len(packaged)
    assert walks == {(name, seed) for name, seed, _ in default_model.CALIBRATION_WALKS}


def test_bad_calibration_files_are_one_line_model_errors(tmp_path: Path) -> None:
    """The covariance calibration loads through the same reader as the network: a missing,
    undecodable or non-JSON file is a ModelError naming it (an undecodable one used to
    escape as a UnicodeDecodeError)."""
    from marker_locator.fixes import CovarianceModel

    assert CovarianceModel.load() is not None  # the packaged default
    missing = tmp_path / "missing.json"
    with pytest.raises(ModelError, match=f"{missing}: calibration file not found"):
        CovarianceModel.load(missing)
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ModelError, match=f"{binary}: cannot read"):
        CovarianceModel.load(binary)
    notjson = tmp_path / "notjson.json"
    notjson.write_text("{not json")
    with pytest.raises(ModelError, match=f"{notjson}: not valid JSON"):
        CovarianceModel.load(notjson)
