"""Per-seed sensor figures: each recording gets its own phone, its own way of holding it and
its own AR session, drawn from the realistic ranges below instead of one fixed set.

`./indoorloc sim` draws them by default (`--nominal` keeps the documented fixed figures of
the parameter dataclasses in sensors.py and trajectory.py); the Python API
(`scenario.simulate` / `scenario.run`) draws them only with `sensor_draws=True`. The draws
come from their own generator (`model_rng(seed, "figures")`, and `"tags"` for the marker
layout), so they are deterministic per seed and leave every other model's random numbers
unchanged: a drawn run differs from the nominal run of the same seed only through the
figures. Every distribution is bounded (uniform or log-uniform between two limits), so no
seed gets an absurd figure. docs/simulator.md lists the ranges and their sources.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..mapsrc import MarkerSpec
from .buildings import MARKER_HEIGHT_M, MARKER_WALL_OFFSET_M, Building

if TYPE_CHECKING:
    from .scenario import ScenarioSpec

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FigureRange:
    """One drawn figure: `key` (model.name), its limits, distribution and unit.

    `dist`: "uniform" in [lo, hi]; "loguniform" (log-uniform in [lo, hi]); "signed" (a
    log-uniform magnitude in [lo, hi] with a random sign); "symmetric" (uniform in
    [-hi, hi])."""

    key: str
    lo: float
    hi: float
    dist: str
    unit: str
    nominal: str
    """The nominal model it replaces (the `--nominal` figure)."""


RANGES: tuple[FigureRange, ...] = (
    # raw phone gyro: turn-on zero-rate offset per axis, before any OS calibration converges
    FigureRange("imu.gyro_bias_x_dps", 0.05, 1.0, "signed", "deg/s", "N(0, 0.1) deg/s"),
    FigureRange("imu.gyro_bias_y_dps", 0.05, 1.0, "signed", "deg/s", "N(0, 0.1) deg/s"),
    FigureRange("imu.gyro_bias_z_dps", 0.05, 1.0, "signed", "deg/s", "N(0, 0.1) deg/s"),
    FigureRange("imu.gyro_scale_x", 0.0, 0.01, "symmetric", "1", "N(0, 0.3 %)"),
    FigureRange("imu.gyro_scale_y", 0.0, 0.01, "symmetric", "1", "N(0, 0.3 %)"),
    FigureRange("imu.gyro_scale_z", 0.0, 0.01, "symmetric", "1", "N(0, 0.3 %)"),
    FigureRange("imu.accel_scale_x", 0.0, 0.01, "symmetric", "1", "N(0, 0.5 %)"),
    FigureRange("imu.accel_scale_y", 0.0, 0.01, "symmetric", "1", "N(0, 0.5 %)"),
    FigureRange("imu.accel_scale_z", 0.0, 0.01, "symmetric", "1", "N(0, 0.5 %)"),
    FigureRange("imu.gyro_bias_rw", 1e-5, 5e-5, "loguniform", "rad/s/sqrt(s)", "2e-5"),
    # the AR session's drift
    FigureRange("vio.yaw_bias_dps", 0.015, 0.07, "loguniform", "deg/s", "0.04"),
    FigureRange("vio.yaw_turn_scale", 0.001, 0.006, "uniform", "1", "0.003"),
    FigureRange("vio.scale_error", 0.0, 0.03, "symmetric", "1", "N(0, 1 %)"),
    FigureRange("vio.drift_per_m", 0.01, 0.03, "uniform", "1", "0.02"),
    # how the phone is held
    FigureRange("walk.pitch_mean_deg", 2.0, 20.0, "uniform", "deg", "U(4, 12) deg"),
    # plane detection: noise and lateness
    FigureRange("planes.angle_sigma_deg", 0.5, 2.0, "uniform", "deg", "1.0"),
    FigureRange("planes.offset_sigma_m", 0.01, 0.05, "uniform", "m", "0.02"),
    FigureRange("planes.endpoint_sigma_m", 0.02, 0.08, "uniform", "m", "0.03"),
    FigureRange("planes.min_length_m", 0.3, 1.2, "uniform", "m", "0.4"),
    FigureRange("planes.p_observe", 0.6, 0.9, "uniform", "1", "0.8"),
    FigureRange("planes.range_m", 3.5, 5.0, "uniform", "m", "4.5"),
    # magnetometer: disturbance level of the building, residual hard iron
    FigureRange("mag.anomaly_scale", 0.5, 2.0, "loguniform", "1", "1.0"),
    FigureRange("mag.hard_iron_ut", 0.5, 4.0, "loguniform", "uT", "1.5"),
)
"""Every drawn figure, in draw order (append new ones at the end: earlier draws stay)."""

BY_KEY: dict[str, FigureRange] = {r.key: r for r in RANGES}


@dataclass(frozen=True)
class TagDraws:
    """How the marker layout is varied per seed (scenarios with `tag_draws`)."""

    shift_m: float = 0.75
    """Each of the building's tags slides along its plain wall stretch by U(-s, s), clipped so
    that it stays on the stretch 0.1 m clear of its ends."""
    head_on_prob: float = 0.5
    """At the end of each straight leg of the route, the wall the walker walks towards gets a
    tag with this probability (a head-on approach over the whole leg)."""
    head_on_offset_m: float = 1.0
    """Its lateral offset from the walking line, U(-o, o)."""
    head_on_size_range_m: tuple[float, float] = (0.15, 0.30)
    head_on_max_ahead_m: float = 4.0
    """The wall must be at most this far beyond the leg's end (the corner's far wall)."""
    min_leg_m: float = 8.0
    """Legs shorter than this get no head-on tag."""
    min_separation_m: float = 1.0
    """No two tags closer than this."""


TAGS = TagDraws()


def draw(rng: np.random.Generator) -> dict[str, float]:
    """One value per figure of `RANGES`; two numbers drawn per figure (value, sign)."""
    out: dict[str, float] = {}
    for r in RANGES:
        u, s = float(rng.random()), float(rng.random())
        if r.dist == "uniform":
            v = r.lo + (r.hi - r.lo) * u
        elif r.dist == "loguniform":
            v = math.exp(math.log(r.lo) + (math.log(r.hi) - math.log(r.lo)) * u)
        elif r.dist == "signed":
            v = math.exp(math.log(r.lo) + (math.log(r.hi) - math.log(r.lo)) * u)
            v = v if s < 0.5 else -v
        elif r.dist == "symmetric":
            v = r.hi * (2.0 * u - 1.0)
        else:  # pragma: no cover - a programming error in RANGES
            raise ValueError(f"unknown distribution {r.dist!r}")
        out[r.key] = v
    return out


def in_range(key: str, value: float) -> bool:
    """True if `value` lies within the documented range of figure `key`."""
    r = BY_KEY[key]
    a = abs(value) if r.dist in ("signed", "symmetric") else value
    lo = r.lo if r.dist != "symmetric" else 0.0
    return lo - 1e-12 <= a <= r.hi + 1e-12


def apply(spec: ScenarioSpec, v: dict[str, float]) -> ScenarioSpec:
    """The scenario's models with the drawn figures `v` in place of the nominal ones."""

    def xyz(fmt: str, k: float = 1.0) -> tuple[float, float, float]:
        return (k * v[fmt.format("x")], k * v[fmt.format("y")], k * v[fmt.format("z")])

    imu = dataclasses.replace(
        spec.imu,
        gyro_bias0_rps=xyz("imu.gyro_bias_{}_dps", math.pi / 180.0),
        gyro_scale_error=xyz("imu.gyro_scale_{}"),
        accel_scale_error=xyz("imu.accel_scale_{}"),
        gyro_bias_rw_rps_rt_s=v["imu.gyro_bias_rw"],
    )
    vio = dataclasses.replace(
        spec.vio,
        yaw_bias_dps=v["vio.yaw_bias_dps"],
        yaw_turn_scale=v["vio.yaw_turn_scale"],
        scale_error=v["vio.scale_error"],
        drift_per_m_sigma=v["vio.drift_per_m"],
    )
    p = v["walk.pitch_mean_deg"]
    walk = dataclasses.replace(spec.walk, pitch_mean_range_deg=(p, p))
    planes = dataclasses.replace(
        spec.planes,
        angle_sigma_deg=v["planes.angle_sigma_deg"],
        offset_sigma_m=v["planes.offset_sigma_m"],
        endpoint_sigma_m=v["planes.endpoint_sigma_m"],
        min_length_m=v["planes.min_length_m"],
        p_observe=v["planes.p_observe"],
        range_m=v["planes.range_m"],
    )
    mag = dataclasses.replace(
        spec.mag, anomaly_scale=v["mag.anomaly_scale"], hard_iron_ut=v["mag.hard_iron_ut"]
    )
    return dataclasses.replace(spec, imu=imu, vio=vio, walk=walk, planes=planes, mag=mag)


# --------------------------------------------------------------------------- tag layout
def _host_segment(walls: FloatArray, m: MarkerSpec) -> int | None:
    """Index of the wall segment a tag hangs on (its centre within 1 cm, parallel to it)."""
    c = np.array([m.x, m.y]) - MARKER_WALL_OFFSET_M * m.normal[:2]
    a, b = walls[:, :2], walls[:, 2:]
    ab = b - a
    ll = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", c - a, ab) / np.maximum(ll, 1e-12), 0.0, 1.0)
    d = np.linalg.norm(a + t[:, None] * ab - c, axis=1)
    along = np.abs(ab @ m.normal[:2]) / np.sqrt(np.maximum(ll, 1e-12))
    ok = np.nonzero((d < 0.01) & (along < 1e-3))[0]
    return int(ok[np.argmin(d[ok])]) if len(ok) else None


def _ray_hit(walls: FloatArray, o: FloatArray, d: FloatArray) -> tuple[int, float, float] | None:
    """First wall hit by the ray o + s d (s > 0.05): (segment, s, position v along it)."""
    a, ab = walls[:, :2], walls[:, 2:] - walls[:, :2]
    den = d[0] * ab[:, 1] - d[1] * ab[:, 0]
    ac = a - o
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (ac[:, 0] * ab[:, 1] - ac[:, 1] * ab[:, 0]) / den
        v = (ac[:, 0] * d[1] - ac[:, 1] * d[0]) / den
    ok = (np.abs(den) > 1e-12) & (s > 0.05) & (v >= 0.0) & (v <= 1.0)
    if not np.any(ok):
        return None
    j = int(np.nonzero(ok)[0][np.argmin(s[ok])])
    return j, float(s[j]), float(v[j])


def _clear(walls: FloatArray, p: FloatArray, q: FloatArray, skip: int) -> bool:
    """No wall but `skip` crosses the segment p -> q."""
    a, ab = walls[:, :2], walls[:, 2:] - walls[:, :2]
    d = q - p
    den = d[0] * ab[:, 1] - d[1] * ab[:, 0]
    ac = a - p
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (ac[:, 0] * ab[:, 1] - ac[:, 1] * ab[:, 0]) / den
        v = (ac[:, 0] * d[1] - ac[:, 1] * d[0]) / den
    hit = (np.abs(den) > 1e-12) & (s > 1e-6) & (s < 1.0 - 1e-6) & (v >= 0.0) & (v <= 1.0)
    hit[skip] = False
    return not bool(np.any(hit))


def draw_tags(
    building: Building, rng: np.random.Generator, p: TagDraws = TAGS
) -> tuple[tuple[MarkerSpec, ...], dict[str, Any]]:
    """The building's tags slid along their walls, plus head-on tags at the ends of the
    route's legs; and a record of what was drawn (for scenario.json)."""
    walls = np.asarray(building.walls, float)
    out: list[MarkerSpec] = []
    shifts: list[dict[str, float]] = []
    for m in building.markers:
        u = float(rng.uniform(-p.shift_m, p.shift_m))
        j = _host_segment(walls, m)
        if j is None:
            out.append(m)
            shifts.append({"id": m.id, "shift_m": 0.0})
            continue
        a, b = walls[j, :2], walls[j, 2:]
        length = float(np.linalg.norm(b - a))
        e = (b - a) / length
        c = np.array([m.x, m.y])
        at = float(np.dot(c - a, e))
        margin = m.size_m / 2.0 + 0.1
        new_at = min(max(at + u, margin), length - margin) if length > 2 * margin else at
        q = c + (new_at - at) * e
        out.append(dataclasses.replace(m, x=round(float(q[0]), 6), y=round(float(q[1]), 6)))
        shifts.append({"id": m.id, "shift_m": round(new_at - at, 4)})

    route = np.asarray(building.route, float)
    n = len(route)
    legs = [(i, (i + 1) % n) for i in range(n)] if building.route_closed else [
        (i, i + 1) for i in range(n - 1)
    ]
    next_id = max([m.id for m in building.markers], default=-1) + 1
    head_on: list[dict[str, float]] = []
    for i0, i1 in legs:
        coin, off_u, size_u = float(rng.random()), float(rng.random()), float(rng.random())
        a, b = route[i0], route[i1]
        leg = float(np.linalg.norm(b - a))
        if coin >= p.head_on_prob or leg < p.min_leg_m:
            continue
        d = (b - a) / leg
        hit = _ray_hit(walls, b, d)
        if hit is None or hit[1] > p.head_on_max_ahead_m:
            continue
        j, _, v = hit
        wa, wb = walls[j, :2], walls[j, 2:]
        length = float(np.linalg.norm(wb - wa))
        e = (wb - wa) / length
        if abs(float(np.dot(e, d))) > math.sin(math.radians(20.0)):
            continue  # not facing the walker
        size = p.head_on_size_range_m[0] + (
            p.head_on_size_range_m[1] - p.head_on_size_range_m[0]
        ) * size_u
        at = v * length + p.head_on_offset_m * (2.0 * off_u - 1.0)
        margin = size / 2.0 + 0.1
        if not margin <= at <= length - margin:
            continue
        nrm = np.array([-e[1], e[0]])
        if float(np.dot(nrm, d)) > 0.0:
            nrm = -nrm  # facing back along the leg
        c = wa + at * e
        if any(math.hypot(m.x - c[0], m.y - c[1]) < p.min_separation_m for m in out):
            continue
        if not _clear(walls, b - min(leg, 12.0) * d, c + 0.01 * nrm, j):
            continue
        face = c + MARKER_WALL_OFFSET_M * nrm
        yaw = round(math.degrees(math.atan2(nrm[1], nrm[0])), 6)
        tag = MarkerSpec(
            next_id,
            round(float(face[0]), 6),
            round(float(face[1]), 6),
            MARKER_HEIGHT_M,
            yaw,
            round(size, 3),
        )
        out.append(tag)
        head_on.append(
            {"id": next_id, "x": tag.x, "y": tag.y, "size_m": tag.size_m, "leg_m": round(leg, 2)}
        )
        next_id += 1
    return tuple(out), {"shifted": shifts, "head_on": head_on}
