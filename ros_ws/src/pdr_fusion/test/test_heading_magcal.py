"""The heading filter's magnetometer mechanisms on seeded synthetic signals: the residual
hard-iron offset observed with the gyro (magcal.py), the running-median references (a
start inside a disturbance, the restart when the accepted field changes), and the start when
every magnetometer sample is disturbed."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from indoorloc_core.geometry import wrap_angle
from pdr_fusion.heading import HeadingConfig, HeadingFilter, mag_heading
from pdr_fusion.magcal import RotationPairs, field_heading_jacobian

EARTH_UT = np.array([0.0, 22.0, -40.0])  # magnetic east, north, up (uT)
Attitude = Callable[[float], Rotation]


def _turning(t: float) -> Rotation:
    """A hand-held phone: slow turns of the walker plus a few degrees of roll and pitch."""
    yaw = 1.3 * math.sin(0.12 * t) + 0.04 * t
    return Rotation.from_euler("ZYX", [yaw, 0.06 * math.sin(0.9 * t + 1.0),
                                       0.1 * math.sin(1.3 * t)])


def _run(cfg: HeadingConfig, attitude: Attitude, seconds: float, *,
         hard_iron_ut: tuple[float, float, float] = (0.0, 0.0, 0.0),
         bias_rps: float = 0.0, gyro_noise_rps: float = 1e-3,
         field: Callable[[float], np.ndarray] | None = None,
         mag: bool = True, seed: int = 0) -> tuple[HeadingFilter, np.ndarray, np.ndarray]:
    """Drive a HeadingFilter (walking axis x, the true up vector) with the gyro and the
    magnetometer (50 Hz) of a phone following `attitude`; the field in the world is
    `field(t)` (uT, default the Earth's). Returns the filter, times and heading errors (rad)
    while it is started."""
    rng = np.random.default_rng(seed)
    h = HeadingFilter(cfg, "x")
    dt = 0.01
    hi = np.asarray(hard_iron_ut)
    ts, errs = [], []
    r0 = attitude(0.0)
    for k in range(int(seconds / dt)):
        t = k * dt
        r1 = attitude(t + dt)
        w = (r0.inv() * r1).as_rotvec() / dt  # body rate over the step
        up = tuple(r0.inv().apply([0.0, 0.0, 1.0]))
        g = w + bias_rps * np.asarray(up) + gyro_noise_rps * rng.standard_normal(3)
        h.propagate(t, dt, (float(g[0]), float(g[1]), float(g[2])), up)
        if mag and k % 2 == 0:
            b_w = EARTH_UT if field is None else field(t)
            m = r0.inv().apply(b_w) + hi + 0.4 * rng.standard_normal(3)
            h.mag_update(t, tuple(float(v) * 1e-6 for v in m), up)
        if h.initialized:
            x_w = r0.apply([1.0, 0.0, 0.0])
            ts.append(t)
            errs.append(float(wrap_angle(h.psi - math.atan2(x_w[1], x_w[0]))))
        r0 = r1
    return h, np.asarray(ts), np.asarray(errs)


def test_rotation_pairs_give_equation_1() -> None:
    """z = m2 - Q m1 equals (I - Q) h exactly for a world-fixed field and a body offset."""
    pairs = RotationPairs(1.0)
    h = np.array([3.0, -2.0, 1.0])
    dt = 0.005
    out = None
    for k in range(0, 202):
        t = k * dt
        r = Rotation.from_euler("ZYX", [0.8 * t, 0.3 * t, -0.2 * t])
        if k:
            w = (Rotation.from_euler("ZYX", [0.8 * (t - dt), 0.3 * (t - dt), -0.2 * (t - dt)])
                 .inv() * r).as_rotvec() / dt
            pairs.gyro(dt, (float(w[0]), float(w[1]), float(w[2])))
        if k in (1, 201):
            m = r.inv().apply(EARTH_UT) + h
            out = pairs.pair(t, (float(m[0]), float(m[1]), float(m[2])))
    assert out is not None
    z, hm = out
    assert np.abs(hm).max() > 0.3  # the phone turned: h is observable
    assert z == pytest.approx(hm @ h, abs=1e-3)


def test_field_heading_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        r = Rotation.from_euler("ZYX", rng.uniform([-3, -0.5, -0.5], [3, 0.5, 0.5]))
        up = tuple(r.inv().apply([0.0, 0.0, 1.0]))
        f = r.inv().apply(EARTH_UT) + rng.normal(0.0, 3.0, 3)
        jac = field_heading_jacobian(tuple(f), up)
        assert jac is not None
        num = np.zeros(3)
        for i in range(3):
            d = np.zeros(3)
            d[i] = 1e-4
            p1 = mag_heading(tuple(f + d), up, (1.0, 0.0, 0.0))
            p0 = mag_heading(tuple(f - d), up, (1.0, 0.0, 0.0))
            assert p1 is not None and p0 is not None
            num[i] = float(wrap_angle(p1 - p0)) / 2e-4
        assert jac == pytest.approx(num, abs=1e-6)


def test_hard_iron_offset_is_estimated_and_removed_from_the_heading() -> None:
    """A residual offset of 5 uT turns the magnetic heading by up to 13 deg as the phone
    turns; estimated from the gyro, it leaves the heading within a few degrees, where the
    filter without the estimate follows the error."""
    hi = (3.0, -4.0, 1.0)
    cfg = HeadingConfig()
    h, ts, errs = _run(cfg, _turning, 120.0, hard_iron_ut=hi, bias_rps=math.radians(0.3))
    late = ts > 40.0
    assert h.hard_iron[:2] == pytest.approx(hi[:2], abs=0.5)
    assert np.degrees(np.sqrt(np.mean(errs[late] ** 2))) < 1.5
    assert h.counts["hard_iron_used"] > 80
    assert h.bias == pytest.approx(math.radians(0.3), abs=math.radians(0.08))
    off, ts0, errs0 = _run(HeadingConfig(hard_iron_sigma0_ut=0.0), _turning, 120.0,
                           hard_iron_ut=hi, bias_rps=math.radians(0.3))
    assert np.all(off.hard_iron == 0.0)
    assert np.degrees(np.abs(errs0[ts0 > 40.0]).max()) > 6.0


@pytest.mark.parametrize("hard_iron_sigma0_ut", [0.0, 5.0])
def test_a_start_inside_a_disturbance_is_corrected_and_its_references_replaced(
        hard_iron_sigma0_ut: float) -> None:
    """The walk starts in a steady disturbance (15 uT sideways and 8 uT down for the first
    20 s: heading off by ~35 deg, |m| and dip off), then the Earth's field. The references
    learnt at the start must give way to the Earth's field (running medians), and the
    heading learnt from the disturbance must be restarted rather than its 35 deg taken for
    a gyro bias or a hard-iron offset."""
    def field(t: float) -> np.ndarray:
        return EARTH_UT + (np.array([15.0, 0.0, -8.0]) if t < 20.0 else 0.0)

    bias = math.radians(0.2)
    h, ts, errs = _run(HeadingConfig(hard_iron_sigma0_ut=hard_iron_sigma0_ut), _turning,
                       140.0, field=field, bias_rps=bias)
    earth_norm = float(np.linalg.norm(EARTH_UT))
    earth_dip = math.atan2(-EARTH_UT[2], math.hypot(EARTH_UT[0], EARTH_UT[1]))
    assert abs(math.degrees(errs[0])) > 20.0  # it did start from the disturbed field
    assert h.ref_norm_ut == pytest.approx(earth_norm, abs=1.0)
    assert h.ref_dip_rad == pytest.approx(earth_dip, abs=math.radians(1.0))
    assert h.counts["restarts"] == 1
    assert np.degrees(np.abs(errs[ts > 70.0]).max()) < 3.0
    assert h.bias == pytest.approx(bias, abs=math.radians(0.05))
    assert np.abs(h.hard_iron).max() < 0.5


def test_start_when_every_sample_is_disturbed() -> None:
    """A field whose direction keeps drifting against the gyro (16 deg/s: every sample
    fails the gyro test): the heading still starts after `mag_start_timeout_s`, with a
    variance that says it is uncertain."""
    def field(t: float) -> np.ndarray:
        a = math.radians(16.0) * t
        c, s = math.cos(a), math.sin(a)
        return np.array([c * EARTH_UT[0] - s * EARTH_UT[1], s * EARTH_UT[0] + c * EARTH_UT[1],
                         EARTH_UT[2]])

    cfg = HeadingConfig(hard_iron_sigma0_ut=0.0)
    h, ts, _ = _run(cfg, lambda t: Rotation.from_euler("ZYX", [0.2, 0.0, 0.0]), 14.0,
                    field=field)
    assert h.initialized and h.referenced
    assert ts[0] == pytest.approx(cfg.mag_start_timeout_s, abs=0.2)
    assert math.sqrt(h.variance) > cfg.mag_sigma_rad


NEW_KEYS = ("mag_reference_window_s", "mag_start_timeout_s", "hard_iron_sigma0_ut",
            "hard_iron_rw_ut_per_sqrt_s", "hard_iron_window_s", "hard_iron_pair_sigma_ut",
            "hard_iron_gate_chi2")


def test_node_parameters_match_the_filter_defaults_and_are_documented() -> None:
    """The node (PARAMS, config YAML) and the library (HeadingConfig, used by the benches)
    start from the same values; every key of these mechanisms has its comment in the YAML."""
    from pathlib import Path

    from indoorloc_core.params import load_ros_params
    from pdr_fusion.component import PARAMS, build_configs

    defaults = {p.name: p.default for p in PARAMS}
    pdr, _ = build_configs(defaults)
    ref = HeadingConfig()
    for f in ("mag_reference_window_s", "mag_start_timeout_s", "hard_iron_sigma0_ut",
              "hard_iron_rw_ut_rt_s", "hard_iron_window_s", "hard_iron_pair_sigma_ut",
              "hard_iron_gate_chi2"):
        assert getattr(pdr.heading, f) == pytest.approx(getattr(ref, f)), f
    path = Path(__file__).resolve().parents[1] / "config" / "pdr_fusion.yaml"
    values = load_ros_params(path)["pdr_fusion"]
    lines = path.read_text(encoding="utf-8").splitlines()
    for key in NEW_KEYS:
        assert values[key] == defaults[key], key
        i = next(k for k, line in enumerate(lines) if line.strip().startswith(key + ":"))
        assert lines[i - 1].strip().startswith("#") and "Default:" in "".join(lines[i - 3:i])
