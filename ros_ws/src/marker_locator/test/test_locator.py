"""The per-frame pipeline: the fix against the truth, its covariance, several tags, the
camera mounting, the heading sources."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from indoorloc_core.geometry import quat_from_rotmat
from marker_locator.attitude import GRAVITY_MPS2, ImuSample, Mounting
from marker_locator.estimators import DistanceNet
from marker_locator.fixes import CovarianceModel
from marker_locator.images import CameraModel
from marker_locator.locator import LocatorConfig, MarkerLocator
from marker_locator.resection import exp_so3

NS = 1_000_000_000


def _locator(markers: list[Any], **kw: Any) -> MarkerLocator:
    loc = MarkerLocator(LocatorConfig(**kw), DistanceNet.load(), CovarianceModel.load())
    loc.set_markers(markers)
    return loc


def _hold_still(loc: MarkerLocator, r_map_base: np.ndarray, t_ns: int,
                orientation: np.ndarray | None = None, yaw_var: float | None = None) -> None:
    """Half a second of IMU at rest in attitude `r_map_base` (with an orientation)."""
    f = r_map_base.T @ np.array([0.0, 0.0, GRAVITY_MPS2])
    q = quat_from_rotmat(orientation) if orientation is not None else None
    for i in range(50):
        loc.on_imu(ImuSample(t_ns - (49 - i) * NS // 100, f, np.zeros(3), q, yaw_var))


@pytest.mark.parametrize("method", ["pinhole", "mlp", "pnp"])
@pytest.mark.parametrize("dist,angle", [(2.5, 20.0), (5.0, 35.0)])
def test_fix_against_truth(render: Callable[..., Any], markers: list[Any], k: np.ndarray,
                           method: str, dist: float, angle: float) -> None:
    loc = _locator(markers, method=method)
    cam = CameraModel(640, 480, k)
    bounds = {"pinhole": 0.12 * dist + 0.1, "mlp": 0.05 * dist + 0.1, "pnp": 0.05 * dist + 0.1}
    for seed in range(2):
        view = render(markers[2], dist, angle, roll_deg=-6.0, seed=seed)
        t_ns = (10 + 10 * seed) * NS
        r_mb = view.r_map_cam @ loc.config.mounting.r_base_cam.T
        _hold_still(loc, r_mb, t_ns)
        res = loc.process(t_ns, view.gray, cam)
        fix = res.fixes.get(method)
        assert fix is not None, res.refused
        err = float(np.linalg.norm((fix.p_base - view.t_map_cam)[:2]))
        assert err < bounds[method]
        cov = fix.cov
        assert np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(cov) > 0)
        assert np.allclose(cov, cov.T)
        # the orientation of the fix is the device's
        assert float(np.degrees(np.arccos((np.trace(fix.r_map_base.T @ r_mb) - 1) / 2))) < 3.0


def test_covariance_grows_with_distance(render: Callable[..., Any], markers: list[Any],
                                        k: np.ndarray) -> None:
    loc = _locator(markers, method="mlp", heading_source="tag", track_heading=False)
    cam = CameraModel(640, 480, k)
    sig = []
    for i, dist in enumerate((2.0, 3.5, 5.0)):
        view = render(markers[2], dist, 30.0, seed=i)
        t_ns = (10 + 10 * i) * NS
        _hold_still(loc, view.r_map_cam @ loc.config.mounting.r_base_cam.T, t_ns)
        fix = loc.process(t_ns, view.gray, cam).fixes.get("mlp")
        assert fix is not None
        sig.append(fix.sigma_xy_m)
    assert sig[0] < sig[1] < sig[2]


def test_several_tags_are_combined(render: Callable[..., Any], markers: list[Any],
                                   k: np.ndarray) -> None:
    loc = _locator(markers, method="mlp")
    view = render(markers[0], 4.0, 10.0, seed=3)
    _hold_still(loc, view.r_map_cam @ loc.config.mounting.r_base_cam.T, 10 * NS)
    res = loc.process(10 * NS, view.gray, CameraModel(640, 480, k))
    fix = res.fixes["mlp"]
    assert set(fix.tag_ids) == {3, 17}
    assert float(np.linalg.norm((fix.p_base - view.t_map_cam)[:2])) < 0.25


def test_mounting_moves_base_not_camera(render: Callable[..., Any], markers: list[Any],
                                        k: np.ndarray) -> None:
    """A camera 10 cm ahead of and 5 cm above base_link, pitched 10 deg down: the fix is
    base_link's pose, p_b = p_c - R_mb t_bc."""
    mnt = Mounting.from_params(0.1, 0.0, 0.05, 0.0, 10.0, 0.0)
    loc = _locator(markers, method="pnp", mounting=mnt)
    view = render(markers[2], 3.0, 25.0, seed=4)
    r_mb = view.r_map_cam @ mnt.r_base_cam.T
    p_base = view.t_map_cam - r_mb @ mnt.t_base_cam
    _hold_still(loc, r_mb, 10 * NS)
    fix = loc.process(10 * NS, view.gray, CameraModel(640, 480, k)).fixes["pnp"]
    assert float(np.linalg.norm(fix.p_base - p_base)) < 0.1
    assert float(np.linalg.norm(fix.p_cam - view.t_map_cam)) < 0.1


def test_imu_orientation_heading_is_used(render: Callable[..., Any], markers: list[Any],
                                         k: np.ndarray) -> None:
    """With heading_source imu, the fix's heading is the IMU orientation's yaw (plus the
    offset): a 3 deg yaw error there swings the fix by d x 3 deg about the tag."""
    cfg: dict[str, Any] = {"method": "mlp", "heading_source": "imu",
                           "imu_yaw_offset_rad": math.radians(30.0)}
    loc = _locator(markers, **cfg)
    view = render(markers[2], 5.0, 20.0, seed=5)
    r_mb = view.r_map_cam @ loc.config.mounting.r_base_cam.T
    # the IMU's world frame is turned 30 deg from map, and its yaw is 3 deg off
    world = exp_so3(np.array([0.0, 0.0, math.radians(-30.0)])) @ \
        exp_so3(np.array([0.0, 0.0, math.radians(3.0)])) @ r_mb
    _hold_still(loc, r_mb, 10 * NS, orientation=world, yaw_var=math.radians(2.0) ** 2)
    fix = loc.process(10 * NS, view.gray, CameraModel(640, 480, k)).fixes["mlp"]
    assert fix.heading_source == "imu"
    err = float(np.linalg.norm((fix.p_base - view.t_map_cam)[:2]))
    assert err == pytest.approx(5.0 * math.radians(3.0), abs=0.12)
    assert math.sqrt(fix.cov[5, 5]) == pytest.approx(math.radians(2.0))
    # auto fuses it with the tags' heading: closer to the truth than the IMU alone
    loc2 = _locator(markers, **{**cfg, "heading_source": "auto"})
    _hold_still(loc2, r_mb, 10 * NS, orientation=world, yaw_var=math.radians(2.0) ** 2)
    fix2 = loc2.process(10 * NS, view.gray, CameraModel(640, 480, k)).fixes["mlp"]
    assert fix2.heading_source == "tag+imu"
    assert float(np.linalg.norm((fix2.p_base - view.t_map_cam)[:2])) < err


def test_no_gravity_still_gives_a_pnp_fix(render: Callable[..., Any], markers: list[Any],
                                          k: np.ndarray) -> None:
    loc = _locator(markers, method="pnp")
    view = render(markers[2], 2.5, 30.0, seed=6)
    res = loc.process(10 * NS, view.gray, CameraModel(640, 480, k))
    assert "pnp" in res.fixes
    assert float(np.linalg.norm((res.fixes["pnp"].p_base - view.t_map_cam)[:2])) < 0.15


def test_unknown_ids_are_ignored_and_counted(render: Callable[..., Any], markers: list[Any],
                                             k: np.ndarray) -> None:
    loc = _locator([m for m in markers if m.id != 17], method="mlp")
    view = render(markers[0], 3.0, 25.0, seed=3)
    _hold_still(loc, view.r_map_cam @ loc.config.mounting.r_base_cam.T, 10 * NS)
    res = loc.process(10 * NS, view.gray, CameraModel(640, 480, k))
    assert res.unknown_ids == [17] and loc.stats.unknown_ids == 1
    assert res.fixes["mlp"].tag_ids == (3,), res.refused


def test_bad_config_is_refused() -> None:
    from marker_locator.errors import MarkerLocatorError

    with pytest.raises(MarkerLocatorError, match="method"):
        LocatorConfig(method="sonar")
    with pytest.raises(MarkerLocatorError, match="heading_source"):
        replace(LocatorConfig(), heading_source="stars")


def test_fix_covariance_cross_terms_give_chi2_nees() -> None:
    """Seeded synthetic sightings drawn from the error model (distance, bearing, tilt and a
    heading error shared by the frame's tags): the combined fix's (x, y, yaw) covariance
    gives a NEES of mean 3 (chi-square, 3 dof), and its position-yaw cross terms are right
    in sign and size: the position error left once the true heading error is known,
    e_p - C_py e_yaw / s_yaw^2, has the Schur complement C_p - C_py C_py^T / s_yaw^2 as
    its covariance (mean NEES 2). Flipped cross terms fail that by far."""
    from marker_locator.fixes import combine, sighting

    rng = np.random.default_rng(11)
    centers = [np.array([5.0, 0.0, 1.5]), np.array([5.0, 1.5, 1.5])]
    normal = np.array([-1.0, 0.0, 0.0])
    p_true = np.array([0.5, 0.4, 1.4])
    s_r, s_b, s_t, s_yaw = 0.05, 0.002, 0.01, math.radians(2.0)
    nees3, cond, cond_flipped = [], [], []
    for _ in range(3000):
        dyaw = s_yaw * rng.standard_normal()
        r_err = np.array([[math.cos(dyaw), -math.sin(dyaw), 0.0],
                          [math.sin(dyaw), math.cos(dyaw), 0.0], [0.0, 0.0, 1.0]])
        sights = []
        for c in centers:
            v = c - p_true
            d_true = float(np.linalg.norm(v))
            ray = v / d_true + s_b * rng.standard_normal(3)  # camera -> tag, bearing noise
            ray[2] += s_t * rng.standard_normal()
            ray /= np.linalg.norm(ray)
            # seen in a camera whose estimated rotation (I) is off by -dyaw in heading
            ray_cam = r_err.T @ ray
            d = d_true + s_r * rng.standard_normal()
            sights.append(sighting(0, c, normal, d, ray_cam, np.eye(3),
                                   lambda _d, _t: s_r, s_b, s_t))
        p, cov_p, cov_py = combine(sights, s_yaw)
        e_yaw = -dyaw  # the estimate's heading minus the truth's
        e = np.array([*(p - p_true)[0:2], e_yaw])
        c3 = np.zeros((3, 3))
        c3[0:2, 0:2] = cov_p[0:2, 0:2]
        c3[0:2, 2] = c3[2, 0:2] = cov_py[0:2]
        c3[2, 2] = s_yaw ** 2
        nees3.append(float(e @ np.linalg.solve(c3, e)))
        schur = cov_p[0:2, 0:2] - np.outer(cov_py[0:2], cov_py[0:2]) / s_yaw ** 2
        for sign, out in ((1.0, cond), (-1.0, cond_flipped)):
            r = e[0:2] - sign * cov_py[0:2] * e_yaw / s_yaw ** 2
            out.append(float(r @ np.linalg.solve(schur, r)))
    assert np.mean(nees3) == pytest.approx(3.0, rel=0.1)
    assert np.mean(cond) == pytest.approx(2.0, rel=0.1)
    assert np.mean(cond_flipped) > 20.0


def test_lateral_sigma_enters_across_the_line_of_sight_only() -> None:
    """Hand computation: the lateral term adds sigma_lat^2 e_h e_h^T, e_h the horizontal
    unit vector across the line of sight, and changes nothing else."""
    from marker_locator.fixes import sighting

    center, normal = np.array([4.0, 3.0, 1.5]), np.array([-1.0, 0.0, 0.0])
    ray_cam = np.array([0.6, 0.8, 0.0])  # camera -> tag, horizontal
    args = (7, center, normal, 5.0, ray_cam, np.eye(3), lambda _d, _t: 0.05, 0.001, 0.01)
    base = sighting(*args)
    wide = sighting(*args, 0.04)
    e_h = np.array([0.8, -0.6, 0.0])  # z x e_r, e_r = -ray (tag -> camera)
    assert np.allclose(wide.cov_indep - base.cov_indep, 0.04 ** 2 * np.outer(e_h, e_h))
    assert np.allclose(wide.p_cam, base.p_cam) and np.allclose(wide.j_yaw, base.j_yaw)


def test_lateral_calibration_recovers_a_planted_model() -> None:
    """Seeded synthetic fix records with a heading error and a lateral error of known
    sigma 0.03 + 0.01 d on top of what the fix claims: `fit_lateral` finds (l0, l1), and
    a model file without the field still loads (as (0, 0)); a bad one is refused."""
    from marker_locator.calibrate import Records, fit_lateral
    from marker_locator.errors import ModelError

    rng = np.random.default_rng(5)
    rec = Records()
    for _ in range(4000):
        d = rng.uniform(1.0, 8.0)
        s_yaw, s_claim = math.radians(rng.uniform(0.5, 3.0)), 0.01
        u = np.array([-1.0, 1.0]) / math.sqrt(2.0)  # across the line of sight
        c3 = np.diag([s_claim ** 2, s_claim ** 2, s_yaw ** 2])
        c3[0:2, 0:2] += (d * s_yaw) ** 2 * np.outer(u, u)
        c3[0:2, 2] = c3[2, 0:2] = d * s_yaw ** 2 * u
        e_yaw = s_yaw * rng.standard_normal()
        lat = (0.03 + 0.01 * d) * rng.standard_normal()
        e_xy = d * e_yaw * u + s_claim * rng.standard_normal(2) + lat * u
        rec.fixes.append(("mlp", e_xy, c3[0:2, 0:2], d, 0.3))
        rec.fixes3.append(("mlp", np.array([*e_xy, e_yaw]), c3))
    l0, l1 = fit_lateral(rec) or (math.nan, math.nan)
    assert l0 == pytest.approx(0.03, abs=0.006) and l1 == pytest.approx(0.01, abs=0.002)
    data = CovarianceModel().to_json()
    assert data["lateral"] == [0.0, 0.0]
    del data["lateral"]
    assert CovarianceModel.from_json(data, "old.json").lateral == (0.0, 0.0)
    with pytest.raises(ModelError, match="bad.json: field 'lateral'"):
        CovarianceModel.from_json({**data, "lateral": [0.1, -1]}, "bad.json")
