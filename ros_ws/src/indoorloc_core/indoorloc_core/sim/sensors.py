"""Sensor models of the simulated phone: VIO, vertical planes, IMU, magnetometer, camera.

Each model takes the true walk (`trajectory.Trajectory`), its parameters (a frozen
dataclass whose defaults are the documented figures, docs/simulator.md) and its own random
generator, and returns plain arrays. Every model draws its random numbers for the whole walk
up front or in time order, so a recording cut short is a prefix of the full one.

Conventions: `map` x east, y north, z up; `odom` the drifting, gravity-aligned VIO frame;
`base_link` the phone (x = camera look direction, y left, z up); ZYX Euler angles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter

from ..geometry import R_BASE_CAMERA_DEFAULT
from .buildings import MU0_OVER_4PI, Building
from .trajectory import Poses, Trajectory, quats_from_rpy, rotmats_from_rpy

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

GRAVITY_MPS2 = 9.80665
"""Standard gravity, used for the specific force."""


def _ar1(rng: np.random.Generator, n: int, sigma: float, tau_s: float, dt: float) -> FloatArray:
    """A stationary first-order Gauss-Markov sequence: x[k+1] = a x[k] + sigma sqrt(1-a^2) w,
    a = exp(-dt / tau), started from its stationary distribution. Draws n + 1 normals."""
    a = math.exp(-dt / tau_s) if tau_s > 0 else 0.0
    w = rng.standard_normal(n + 1)
    x0 = sigma * w[0]
    drive = sigma * math.sqrt(max(1.0 - a * a, 0.0)) * w[1:]
    out, _ = lfilter([1.0], [1.0, -a], drive, zi=[a * x0])
    return np.asarray(out)


def _rot2(yaw: FloatArray) -> FloatArray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


# =========================================================================== VIO
@dataclass(frozen=True)
class VioParams:
    """VIO drift and noise (figures and sources in docs/simulator.md)."""

    rate_hz: float = 30.0
    yaw_bias_dps: float = 0.04
    """Constant part of the yaw-rate bias of the VIO heading (random sign)."""
    yaw_bias_var_dps: float = 0.008
    """Stationary sigma of its slowly varying part (Gauss-Markov)."""
    yaw_bias_tau_s: float = 90.0
    yaw_rw_deg_rt_s: float = 0.02
    """Yaw random walk."""
    yaw_turn_scale: float = 0.003
    """Yaw error per radian turned (random sign): rotation scale error."""
    scale_sigma: float = 0.01
    """Constant distance scale error sigma (1 %)."""
    scale_var_sigma: float = 0.005
    scale_tau_s: float = 60.0
    """Slowly varying scale error (Gauss-Markov)."""
    pos_rw_m_rt_m: float = 0.02
    """Horizontal position random walk per square root of distance walked, per axis."""
    drift_per_m_sigma: float = 0.02
    drift_per_m_tau_s: float = 25.0
    """Slowly varying translation error per metre walked (Gauss-Markov, per axis): the
    low-frequency position drift of VIO that is neither yaw nor scale."""
    z_rw_m_rt_m: float = 0.01
    """Vertical position random walk per square root of distance walked."""
    hf_pos_sigma_m: float = 0.004
    hf_pos_tau_s: float = 0.3
    hf_yaw_sigma_deg: float = 0.08
    hf_tilt_sigma_deg: float = 0.05
    hf_ang_tau_s: float = 0.2
    """High-frequency pose jitter (Gauss-Markov)."""
    origin_offset_m: float = 1.0
    """The odom origin is the session start, up to this offset (uniform per axis) from the
    device's position when the recording starts; its yaw is uniform in [-180, 180) deg."""
    twist_lin_sigma_mps: float = 0.02
    twist_ang_sigma_rps: float = 0.005
    """White noise on the reported twist."""
    cov_pos_floor_m: float = 0.01
    cov_pos_per_m: float = 0.02
    cov_z_per_m: float = 0.005
    cov_tilt_deg: float = 0.2
    cov_yaw_floor_deg: float = 0.1
    cov_yaw_dps: float = 0.045
    cov_twist_lin_mps: float = 0.05
    cov_twist_ang_rps: float = 0.02
    """Reported covariances: sigma_xy = hypot(floor, per_m * distance), sigma_z likewise,
    sigma_yaw = hypot(floor, dps * elapsed), roll/pitch constant; twist constant. They stay
    at these nominal figures when the drift figures are drawn per seed (a VIO does not know
    its own drift)."""
    scale_error: float | None = None
    """The constant distance scale error itself (None: drawn N(0, scale_sigma) per run; set
    by the per-seed figure draws, sim/figures.py)."""


@dataclass(frozen=True)
class VioTrack:
    """VIO output at its frame times, and the drift transform that produced it."""

    t: FloatArray
    pos: FloatArray  # (n, 3) in odom
    rpy: FloatArray  # (n, 3) in odom
    quat: FloatArray  # (n, 4)
    pose_sigma: FloatArray  # (n, 6) standard deviations x, y, z, roll, pitch, yaw
    twist_lin: FloatArray  # (n, 3) in base_link
    twist_ang: FloatArray  # (n, 3) in base_link
    drift_yaw: FloatArray  # (n,) yaw of the map -> odom transform at each frame
    drift_t: FloatArray  # (n, 3) its translation: p_odom = Rz(drift_yaw) p_map + drift_t
    draws: dict[str, float] = field(default_factory=dict)

    def to_odom(self, i: int, xy: FloatArray) -> FloatArray:
        """Map points (k, 2) into odom through the VIO pose of frame i."""
        c, s = math.cos(self.drift_yaw[i]), math.sin(self.drift_yaw[i])
        pts = np.asarray(xy, float)
        return np.stack(
            [
                c * pts[:, 0] - s * pts[:, 1] + self.drift_t[i, 0],
                s * pts[:, 0] + c * pts[:, 1] + self.drift_t[i, 1],
            ],
            1,
        )


def vio_track(truth: Poses, p: VioParams, rng: np.random.Generator) -> VioTrack:
    """VIO poses = drift transform(t) applied to the truth, plus high-frequency jitter.

    The drift is integrated like a real odometry's error: the estimated displacement of each
    frame is the true one rotated by the current yaw error, scaled by (1 + scale error), plus
    a random walk that grows with the square root of the distance walked."""
    t = truth.t
    n = len(t)
    dt = 1.0 / p.rate_hz
    yaw0 = float(rng.uniform(-math.pi, math.pi))
    origin = np.array(
        [
            rng.uniform(-1, 1) * p.origin_offset_m,
            rng.uniform(-1, 1) * p.origin_offset_m,
            0.05 * rng.standard_normal(),
        ]
    )
    sign_bias, sign_turn = (
        (1.0 if rng.random() < 0.5 else -1.0),
        (1.0 if rng.random() < 0.5 else -1.0),
    )
    scale0 = p.scale_sigma * float(rng.standard_normal())
    if p.scale_error is not None:
        scale0 = float(p.scale_error)  # the normal above is still drawn: streams unchanged
    bias_var = _ar1(rng, n, math.radians(p.yaw_bias_var_dps), p.yaw_bias_tau_s, dt)
    yaw_rw = math.radians(p.yaw_rw_deg_rt_s) * math.sqrt(dt) * rng.standard_normal(n)
    scale_var = _ar1(rng, n, p.scale_var_sigma, p.scale_tau_s, dt)
    rw_xy = rng.standard_normal((n, 2))
    drift_m = np.stack(
        [_ar1(rng, n, p.drift_per_m_sigma, p.drift_per_m_tau_s, dt) for _ in range(2)], 1
    )
    rw_z = rng.standard_normal(n)
    hf_pos = np.stack([_ar1(rng, n, p.hf_pos_sigma_m, p.hf_pos_tau_s, dt) for _ in range(3)], 1)
    hf_ang = np.stack(
        [
            _ar1(rng, n, math.radians(s), p.hf_ang_tau_s, dt)
            for s in (p.hf_tilt_sigma_deg, p.hf_tilt_sigma_deg, p.hf_yaw_sigma_deg)
        ],
        1,
    )
    tw_l = p.twist_lin_sigma_mps * rng.standard_normal((n, 3))
    tw_a = p.twist_ang_sigma_rps * rng.standard_normal((n, 3))

    # yaw error: d(yaw_err)/dt = bias + slowly varying bias, + turn scale error + random walk
    tt = t - t[0]
    turned = truth.rpy[:, 2] - truth.rpy[0, 2]
    yaw_err = (
        sign_bias * math.radians(p.yaw_bias_dps) * tt
        + np.concatenate([[0.0], np.cumsum(bias_var[:-1]) * dt])
        + sign_turn * p.yaw_turn_scale * turned
        + np.concatenate([[0.0], np.cumsum(yaw_rw[:-1])])
    )
    yaw_err -= yaw_err[0]
    # position: integrate the true displacements through the error model
    dpos = np.diff(truth.pos, axis=0)
    dist = np.linalg.norm(dpos[:, :2], axis=1)
    rot = _rot2(yaw_err[:-1])
    scale = 1.0 + scale0 + scale_var[:-1]
    dxy = np.einsum("nij,nj->ni", rot, dpos[:, :2]) * scale[:, None]
    dxy += p.pos_rw_m_rt_m * np.sqrt(dist)[:, None] * rw_xy[:-1] + drift_m[:-1] * dist[:, None]
    dz = dpos[:, 2] + p.z_rw_m_rt_m * np.sqrt(dist) * rw_z[:-1]
    est = np.zeros((n, 3))
    est[1:, :2] = np.cumsum(dxy, axis=0)
    est[1:, 2] = np.cumsum(dz)  # est = estimated displacement from the start, map-aligned
    # into odom: rotate by the session's yaw, shift to the session origin
    r0 = _rot2(np.array([yaw0]))[0]
    pos = np.empty((n, 3))
    pos[:, :2] = est[:, :2] @ r0.T + origin[:2]
    pos[:, 2] = est[:, 2] + origin[2]
    pos += hf_pos
    rpy = truth.rpy.copy()
    rpy[:, 2] += yaw0 + yaw_err
    rpy += hf_ang
    drift_yaw = yaw0 + yaw_err + hf_ang[:, 2]
    rz = _rot2(drift_yaw)
    drift_t = np.empty((n, 3))
    drift_t[:, :2] = pos[:, :2] - np.einsum("nij,nj->ni", rz, truth.pos[:, :2])
    drift_t[:, 2] = pos[:, 2] - truth.pos[:, 2]

    r_true = rotmats_from_rpy(truth.rpy)
    twist_lin = np.einsum("nji,nj->ni", r_true, truth.vel) + tw_l
    twist_ang = truth.omega_b + tw_a
    walked = truth.dist - truth.dist[0]
    sig = np.empty((n, 6))
    sig[:, 0] = sig[:, 1] = np.hypot(p.cov_pos_floor_m, p.cov_pos_per_m * walked)
    sig[:, 2] = np.hypot(p.cov_pos_floor_m, p.cov_z_per_m * walked)
    sig[:, 3] = sig[:, 4] = math.radians(p.cov_tilt_deg)
    sig[:, 5] = np.hypot(math.radians(p.cov_yaw_floor_deg), math.radians(p.cov_yaw_dps) * tt)
    draws = {
        "odom_yaw_deg": math.degrees(yaw0),
        "odom_origin_x_m": float(origin[0]),
        "odom_origin_y_m": float(origin[1]),
        "odom_origin_z_m": float(origin[2]),
        "yaw_bias_sign": sign_bias,
        "yaw_turn_scale_sign": sign_turn,
        "scale_error": scale0,
    }
    return VioTrack(
        t, pos, rpy, quats_from_rpy(rpy), sig, twist_lin, twist_ang, drift_yaw, drift_t, draws
    )


def vio_errors(truth: Poses, vio: VioTrack) -> tuple[FloatArray, FloatArray]:
    """Horizontal position error (m) and yaw error (rad) of the VIO against the truth after
    aligning the two at the first frame (the drift a localizer has to undo)."""
    c, s = math.cos(-vio.drift_yaw[0]), math.sin(-vio.drift_yaw[0])
    rel = vio.pos[:, :2] - vio.drift_t[0, :2]
    aligned = np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]], 1)
    pos_err = np.linalg.norm(aligned - truth.pos[:, :2], axis=1)
    yaw_err = vio.drift_yaw - vio.drift_yaw[0]
    return pos_err, yaw_err


# =========================================================================== planes
@dataclass(frozen=True)
class PlaneParams:
    """Vertical plane detection, ARKit/ARCore style (docs/simulator.md)."""

    eval_rate_hz: float = 10.0
    """How often the camera's view is checked for planes."""
    publish_rate_hz: float = 2.0
    """Rate of /vio/planes messages (each carries the planes changed since the last)."""
    range_m: float = 4.5
    min_range_m: float = 0.3
    hfov_deg: float = 60.0
    """Horizontal field of view used for detection (the camera's 65 deg minus a margin)."""
    max_incidence_deg: float = 78.0
    """Wall points seen more obliquely than this (ray vs normal) do not count."""
    p_observe: float = 0.8
    """Probability that a visible wall contributes at one check (texture, blur, tracking)."""
    min_length_m: float = 0.4
    """A plane is created once this much of a wall has been seen in one view."""
    sample_step_m: float = 0.05
    """Spacing of the points on each wall used for the visibility test."""
    assoc_perp_m: float = 0.15
    assoc_angle_deg: float = 3.0
    assoc_gap_m: float = 0.5
    """A view of a wall extends an existing plane of that wall if, through the current VIO
    pose, it lies within these distance/angle tolerances of the plane's line and within the
    gap of its extent; otherwise (e.g. after drift on a later lap) it starts a new plane."""
    angle_sigma_deg: float = 1.0
    offset_sigma_m: float = 0.02
    endpoint_sigma_m: float = 0.03
    """Noise of a detected plane: its line's angle and offset, fixed when it is created, and
    each endpoint, redrawn whenever that end grows."""
    min_growth_m: float = 0.02
    """Growth below this is not republished."""
    split_prob: float = 0.12
    split_gap_m: float = 0.1
    merge_delay_range_s: tuple[float, float] = (2.0, 8.0)
    """A wall is sometimes first detected as two planes (split at a random point); they
    merge (the older id absorbs the younger, which is DELETEd) after the delay."""
    people_per_min: float = 1.0
    person_width_m: float = 0.55
    person_life_range_s: tuple[float, float] = (1.5, 4.0)
    """Passers-by standing 2-3.5 m ahead: transient spurious planes, DELETEd 1 s after
    they leave."""
    forget_after_s: float | None = None
    """DELETE planes unseen for this long (None: keep them, as ARKit/ARCore do within a
    session)."""


@dataclass
class _Plane:
    pid: int
    src: int
    o: FloatArray  # a point of the line in odom
    d: FloatArray  # unit direction (increasing along the source's u)
    lam: list[float]  # extent along d: [lo, hi]
    u: list[float]  # seen part of the source, [a, b]
    lim: tuple[float, float]  # allowed u range (split halves)
    partner: int | None = None
    merge_t: float = math.inf
    last_seen: float = 0.0
    published: tuple[float, float] | None = None  # lam when last published

    def segment(self) -> tuple[float, float, float, float]:
        a = self.o + self.lam[0] * self.d
        b = self.o + self.lam[1] * self.d
        return (float(a[0]), float(a[1]), float(b[0]), float(b[1]))


@dataclass(frozen=True)
class PlaneUpdate:
    """One plane change: `action` 0 = ADD (add or replace), 2 = DELETE; segment in odom."""

    pid: int
    action: int
    segment: tuple[float, float, float, float]


@dataclass
class PlaneStats:
    created_wall: int = 0
    created_spurious: int = 0
    splits: int = 0
    merges: int = 0
    deletes: int = 0
    per_source_kind: dict[str, int] = field(default_factory=dict)


class PlaneDetector:
    """Simulates the AR session's vertical plane detection over a walk."""

    def __init__(
        self,
        building: Building,
        people: FloatArray,
        people_t: FloatArray,
        params: PlaneParams,
        rng: np.random.Generator,
    ) -> None:
        self.p = params
        self.rng = rng
        walls = np.asarray(building.walls, float)
        clutter = np.asarray(building.clutter, float).reshape(-1, 4)
        self.src = np.vstack([walls, clutter, np.asarray(people, float).reshape(-1, 4)])
        self.kind = np.array([0] * len(walls) + [1] * len(clutter) + [2] * len(people))
        self.n_static = len(walls) + len(clutter)
        self.people_t = np.asarray(people_t, float).reshape(-1, 2)
        a, b = self.src[:, :2], self.src[:, 2:]
        self.length = np.linalg.norm(b - a, axis=1)
        self.dir = (b - a) / self.length[:, None]
        self.nrm = np.stack([-self.dir[:, 1], self.dir[:, 0]], 1)
        pts, sid, uu = [], [], []
        for j in range(len(self.src)):
            k = max(2, int(math.ceil(self.length[j] / params.sample_step_m)) + 1)
            u = np.linspace(0.0, self.length[j], k)
            pts.append(a[j] + u[:, None] * self.dir[j])
            sid.append(np.full(k, j))
            uu.append(u)
        self.pts = np.vstack(pts)
        self.pts_src = np.concatenate(sid)
        self.pts_u = np.concatenate(uu)
        self.planes: dict[int, _Plane] = {}
        self.by_src: dict[int, list[int]] = {}
        self.next_id = 1
        self.changed: dict[int, PlaneUpdate] = {}
        self.stats = PlaneStats()
        self._people_deleted: set[int] = set()
        self._announced: set[int] = set()  # ids whose ADD has been flushed

    # ----------------------------------------------------------------- visibility
    def visible_runs(
        self, t: float, cam_xy: FloatArray, cam_yaw: float
    ) -> list[tuple[int, float, float]]:
        """(source, u_start, u_end) of the parts of walls and clutter seen from the camera."""
        p = self.p
        active = np.ones(len(self.src), bool)
        if len(self.people_t):
            pt = self.people_t
            active[self.n_static :] = (pt[:, 0] <= t) & (t <= pt[:, 1])
        d = self.pts - cam_xy
        r = np.hypot(d[:, 0], d[:, 1])
        m = (r < p.range_m) & (r > p.min_range_m) & active[self.pts_src]
        if not np.any(m):
            return []
        idx = np.nonzero(m)[0]
        d, r = d[idx], r[idx]
        bearing = np.arctan2(d[:, 1], d[:, 0]) - cam_yaw
        bearing = (bearing + math.pi) % (2.0 * math.pi) - math.pi
        cos_inc = np.abs(np.einsum("ij,ij->i", d, self.nrm[self.pts_src[idx]])) / r
        keep = (np.abs(bearing) < math.radians(p.hfov_deg) / 2.0) & (
            cos_inc > math.cos(math.radians(p.max_incidence_deg))
        )
        idx, d, r = idx[keep], d[keep], r[keep]
        if len(idx) == 0:
            return []
        # occlusion by walls and clutter within range (people are too small to matter)
        occ = np.arange(self.n_static)
        a = self.src[occ, :2]
        b = self.src[occ, 2:]
        ab = b - a
        w = np.clip(np.einsum("ij,ij->i", cam_xy - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
        near = np.hypot(*(a + w[:, None] * ab - cam_xy).T) < p.range_m
        occ, a, ab = occ[near], a[near], ab[near]
        # ray cam + s * d (s in (0, 1)) against segment a + v * ab (v in [0, 1])
        den = d[:, None, 0] * ab[None, :, 1] - d[:, None, 1] * ab[None, :, 0]
        ac = a[None, :, :] - cam_xy
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (ac[..., 0] * ab[None, :, 1] - ac[..., 1] * ab[None, :, 0]) / den
            v = (ac[..., 0] * d[:, None, 1] - ac[..., 1] * d[:, None, 0]) / den
        s_max = 1.0 - 0.02 / r
        hit = (np.abs(den) > 1e-12) & (s > 1e-6) & (s < s_max[:, None]) & (v >= 0.0) & (v <= 1.0)
        hit &= occ[None, :] != self.pts_src[idx][:, None]
        vis = idx[~np.any(hit, axis=1)]
        if len(vis) == 0:
            return []
        runs: list[tuple[int, float, float]] = []
        src, u = self.pts_src[vis], self.pts_u[vis]
        order = np.lexsort((u, src))
        src, u = src[order], u[order]
        brk = np.nonzero((np.diff(src) != 0) | (np.diff(u) > 1.5 * p.sample_step_m + 1e-9))[0]
        starts = np.concatenate([[0], brk + 1])
        ends = np.concatenate([brk, [len(src) - 1]])
        for s0, s1 in zip(starts, ends):
            runs.append((int(src[s0]), float(u[s0]), float(u[s1])))
        return runs

    # ----------------------------------------------------------------- bookkeeping
    def _emit(self, pl: _Plane, force: bool = False) -> None:
        if (
            not force
            and pl.published is not None
            and abs(pl.lam[0] - pl.published[0]) < self.p.min_growth_m
            and abs(pl.lam[1] - pl.published[1]) < self.p.min_growth_m
        ):
            return
        self.changed[pl.pid] = PlaneUpdate(pl.pid, 0, pl.segment())
        pl.published = (pl.lam[0], pl.lam[1])

    def _delete(self, pid: int) -> None:
        pl = self.planes.pop(pid)
        self.by_src[pl.src].remove(pid)
        self.stats.deletes += 1
        if pid not in self._announced:
            self.changed.pop(pid, None)  # never went out: nothing to delete downstream
            return
        self.changed[pid] = PlaneUpdate(pid, 2, pl.segment())

    def _end_lam(self, pl: _Plane, odom_pt: FloatArray) -> float:
        return float(np.dot(odom_pt - pl.o, pl.d)) + self.p.endpoint_sigma_m * float(
            self.rng.standard_normal()
        )

    def _new_plane(
        self, j: int, ua: float, ub: float, lim: tuple[float, float], t: float, to_odom: FloatArray
    ) -> _Plane:
        p = self.p
        c, s = float(to_odom[0, 0]), float(to_odom[1, 0])
        a = self.src[j, :2] + ua * self.dir[j]
        b = self.src[j, :2] + ub * self.dir[j]
        qa, qb = self._apply(to_odom, a), self._apply(to_odom, b)
        base_dir = np.array(
            [c * self.dir[j, 0] - s * self.dir[j, 1], s * self.dir[j, 0] + c * self.dir[j, 1]]
        )
        ang = math.radians(p.angle_sigma_deg) * float(self.rng.standard_normal())
        ca, sa = math.cos(ang), math.sin(ang)
        d = np.array([ca * base_dir[0] - sa * base_dir[1], sa * base_dir[0] + ca * base_dir[1]])
        nrm = np.array([-d[1], d[0]])
        o = 0.5 * (qa + qb) + p.offset_sigma_m * float(self.rng.standard_normal()) * nrm
        pl = _Plane(self.next_id, j, o, d, [0.0, 0.0], [ua, ub], lim, last_seen=t)
        pl.lam = [self._end_lam(pl, qa), self._end_lam(pl, qb)]
        if pl.lam[1] < pl.lam[0] + 0.05:
            pl.lam[1] = pl.lam[0] + 0.05
        self.next_id += 1
        self.planes[pl.pid] = pl
        self.by_src.setdefault(j, []).append(pl.pid)
        if self.kind[j] == 0:
            self.stats.created_wall += 1
        else:
            self.stats.created_spurious += 1
        self._emit(pl, force=True)
        return pl

    @staticmethod
    def _apply(m: FloatArray, xy: FloatArray) -> FloatArray:
        return np.asarray(m[:, :2] @ xy + m[:, 2])

    def _compatible(self, pl: _Plane, qa: FloatArray, qb: FloatArray) -> bool:
        p = self.p
        nrm = np.array([-pl.d[1], pl.d[0]])
        if abs(float(np.dot(qa - pl.o, nrm))) > p.assoc_perp_m:
            return False
        if abs(float(np.dot(qb - pl.o, nrm))) > p.assoc_perp_m:
            return False
        v = qb - qa
        lv = float(np.hypot(*v))
        if lv > 0.2 and abs(
            math.asin(max(-1.0, min(1.0, float(pl.d[0] * v[1] - pl.d[1] * v[0]) / lv)))
        ) > (math.radians(p.assoc_angle_deg)):
            return False
        la, lb = float(np.dot(qa - pl.o, pl.d)), float(np.dot(qb - pl.o, pl.d))
        lo, hi = min(la, lb), max(la, lb)
        return hi >= pl.lam[0] - p.assoc_gap_m and lo <= pl.lam[1] + p.assoc_gap_m

    def _extend(self, pl: _Plane, ua: float, ub: float, to_odom: FloatArray, t: float) -> None:
        j = pl.src
        pl.last_seen = t
        if ua < pl.u[0] - 0.01:
            pl.u[0] = ua
            q = self._apply(to_odom, self.src[j, :2] + ua * self.dir[j])
            pl.lam[0] = min(pl.lam[0], self._end_lam(pl, q))
        if ub > pl.u[1] + 0.01:
            pl.u[1] = ub
            q = self._apply(to_odom, self.src[j, :2] + ub * self.dir[j])
            pl.lam[1] = max(pl.lam[1], self._end_lam(pl, q))
        self._emit(pl)

    def _absorb(self, keep: _Plane, gone: _Plane) -> None:
        """Merge `gone` into `keep` (ARKit keeps the older anchor and removes the other)."""
        ends = [gone.o + gone.lam[0] * gone.d, gone.o + gone.lam[1] * gone.d]
        lams = [float(np.dot(e - keep.o, keep.d)) for e in ends]
        keep.lam = [min(keep.lam[0], *lams), max(keep.lam[1], *lams)]
        keep.u = [min(keep.u[0], gone.u[0]), max(keep.u[1], gone.u[1])]
        keep.lim = (min(keep.lim[0], gone.lim[0]), max(keep.lim[1], gone.lim[1]))
        keep.partner, keep.merge_t = None, math.inf
        self.stats.merges += 1
        self._delete(gone.pid)
        self._emit(keep)

    # ----------------------------------------------------------------- one check
    def observe(
        self, t: float, cam_xy: FloatArray, cam_yaw: float, drift_yaw: float, drift_xy: FloatArray
    ) -> None:
        """Process the camera's view at time t; `drift_*` is the map -> odom transform of
        the VIO pose at that time."""
        p = self.p
        c, s = math.cos(drift_yaw), math.sin(drift_yaw)
        to_odom = np.array([[c, -s, drift_xy[0]], [s, c, drift_xy[1]]])
        # scheduled merges of split planes
        for pid in [q for q, pl in self.planes.items() if pl.merge_t <= t]:
            pl = self.planes.get(pid)
            if pl is None or pl.partner is None:
                continue
            other = self.planes.get(pl.partner)
            if other is None:
                pl.partner, pl.merge_t = None, math.inf
                continue
            keep, gone = (pl, other) if pl.pid < other.pid else (other, pl)
            self._absorb(keep, gone)
        # passers-by who left: delete their planes a second later
        if len(self.people_t):
            for k in np.nonzero(self.people_t[:, 1] + 1.0 <= t)[0]:
                j = self.n_static + int(k)
                if j in self._people_deleted:
                    continue
                self._people_deleted.add(j)
                for pid in list(self.by_src.get(j, [])):
                    self._delete(pid)
        if p.forget_after_s is not None:
            for pid in [q for q, pl in self.planes.items() if t - pl.last_seen > p.forget_after_s]:
                self._delete(pid)

        for j, ua, ub in self.visible_runs(t, cam_xy, cam_yaw):
            if j >= self.n_static and j in self._people_deleted:
                continue
            if self.rng.random() >= p.p_observe:
                continue
            self._observe_run(j, ua, ub, t, to_odom)

    def _observe_run(self, j: int, ua: float, ub: float, t: float, to_odom: FloatArray) -> None:
        p = self.p
        pids = sorted(self.by_src.get(j, []))
        matched: list[_Plane] = []
        for pid in pids:
            pl = self.planes[pid]
            a, b = max(ua, pl.lim[0]), min(ub, pl.lim[1])
            if b - a < 0.05:
                continue
            qa = self._apply(to_odom, self.src[j, :2] + a * self.dir[j])
            qb = self._apply(to_odom, self.src[j, :2] + b * self.dir[j])
            if self._compatible(pl, qa, qb):
                matched.append(pl)
        if matched:
            free = [pl for pl in matched if pl.partner is None]
            locked = [pl for pl in matched if pl.partner is not None]
            for pl in locked:
                self._extend(pl, max(ua, pl.lim[0]), min(ub, pl.lim[1]), to_odom, t)
            if free:
                keep = free[0]
                self._extend(keep, ua, ub, to_odom, t)
                for other in free[1:]:
                    self._absorb(keep, other)
            return
        if ub - ua < p.min_length_m:
            return
        if ub - ua >= 2.0 * p.min_length_m and self.rng.random() < p.split_prob:
            um = ua + (ub - ua) * float(self.rng.uniform(0.3, 0.7))
            g = p.split_gap_m / 2.0
            left = self._new_plane(j, ua, um - g, (-math.inf, um - g), t, to_odom)
            right = self._new_plane(j, um + g, ub, (um + g, math.inf), t, to_odom)
            mt = t + float(self.rng.uniform(*p.merge_delay_range_s))
            left.partner, right.partner = right.pid, left.pid
            left.merge_t = right.merge_t = mt
            self.stats.splits += 1
            return
        self._new_plane(j, ua, ub, (-math.inf, math.inf), t, to_odom)

    def flush(self) -> list[PlaneUpdate]:
        """The changes since the last flush, in id order."""
        out = [self.changed[k] for k in sorted(self.changed)]
        self.changed = {}
        for u in out:
            if u.action == 0:
                self._announced.add(u.pid)
            else:
                self._announced.discard(u.pid)
        return out


def people_planes(
    traj: Trajectory, p: PlaneParams, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """Passers-by as short vertical planes: a Poisson process in time; each stands 2-3.5 m
    ahead on the walker's future path, 0.3-0.8 m to one side, facing the walker +-30 deg.
    Returns (P, 4) segments in map and (P, 2) [t_on, t_off]."""
    total = traj.duration_s
    rate = p.people_per_min / 60.0
    n_max = int(total * rate * 2 + 10)
    gaps = rng.exponential(1.0 / rate, n_max) if rate > 0 else np.full(n_max, np.inf)
    ahead = rng.uniform(2.0, 3.5, n_max)
    side = rng.uniform(0.3, 0.8, n_max) * np.where(rng.random(n_max) < 0.5, -1.0, 1.0)
    turn = np.radians(rng.uniform(-30.0, 30.0, n_max))
    life = rng.uniform(*p.person_life_range_s, n_max)
    t_on = np.cumsum(gaps)
    keep = t_on < total - 1.0
    segs, times = [], []
    for k in np.nonzero(keep)[0]:
        now = traj.at(np.array([t_on[k]]))
        # where the walker will be after `ahead` metres of path
        target = now.dist[0] + ahead[k]
        j = min(int(np.searchsorted(traj.dist, target)), len(traj.t) - 1)
        c = traj.pos[j, :2]
        yaw = traj.rpy[j, 2]
        nrm = np.array([-math.sin(yaw), math.cos(yaw)])
        centre = c + side[k] * nrm
        face = yaw + math.pi / 2.0 + turn[k]  # the body's width runs across the walking dir
        half = 0.5 * p.person_width_m * np.array([math.cos(face), math.sin(face)])
        segs.append([*(centre - half), *(centre + half)])
        times.append([t_on[k], t_on[k] + life[k]])
    return np.asarray(segs, float).reshape(-1, 4), np.asarray(times, float).reshape(-1, 2)


# =========================================================================== IMU
@dataclass(frozen=True)
class ImuParams:
    """MEMS phone IMU (docs/simulator.md: Bosch BMI160/BMI270, ST LSM6DSx class)."""

    rate_hz: float = 100.0
    jitter_s: float = 0.0008
    """Stamps are k / rate + U(0, jitter): uneven, strictly increasing."""
    accel_noise_mps2: float = 0.03
    """White noise per sample (sensor 0.16-0.18 mg/sqrt(Hz) over 50 Hz, plus hand tremor)."""
    accel_bias_mps2: float = 0.08
    """Turn-on bias sigma per axis (factory-trimmed zero-g offset)."""
    accel_bias_rw_mps2_rt_s: float = 1e-4
    accel_scale_sigma: float = 0.005
    gyro_noise_rps: float = 1.05e-3
    """White noise per sample (0.007 deg/s/sqrt(Hz) over 50 Hz, plus tremor)."""
    gyro_bias_rps: float = math.radians(0.1)
    """Turn-on bias sigma per axis (residual after the OS's in-use calibration)."""
    gyro_bias_rw_rps_rt_s: float = 2e-5
    gyro_scale_sigma: float = 0.003
    gravity_mps2: float = GRAVITY_MPS2
    gyro_bias0_rps: tuple[float, float, float] | None = None
    gyro_scale_error: tuple[float, float, float] | None = None
    accel_scale_error: tuple[float, float, float] | None = None
    """The turn-on gyro bias and the per-axis scale errors themselves (None: drawn per run
    from the sigmas above; set by the per-seed figure draws, sim/figures.py)."""


@dataclass(frozen=True)
class ImuData:
    t: FloatArray
    accel: FloatArray
    gyro: FloatArray
    accel_bias0: FloatArray
    gyro_bias0: FloatArray
    accel_scale_error: FloatArray = field(default_factory=lambda: np.zeros(3))
    gyro_scale_error: FloatArray = field(default_factory=lambda: np.zeros(3))


def sensor_times(
    duration_s: float, rate_hz: float, jitter_s: float, rng: np.random.Generator
) -> FloatArray:
    """k / rate + U(0, jitter) for all k with the time within [0, duration]."""
    n = int(math.floor(duration_s * rate_hz - jitter_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz + rng.uniform(0.0, jitter_s, n)
    return np.asarray(t[t <= duration_s])


def imu_samples(traj: Trajectory, p: ImuParams, rng: np.random.Generator) -> ImuData:
    """Specific force f_b = R^T (a + g z) and angular rate in base_link, with scale errors,
    turn-on biases, bias random walks and white noise."""
    t = sensor_times(traj.duration_s, p.rate_hz, p.jitter_s, rng)
    n = len(t)
    ba0 = p.accel_bias_mps2 * rng.standard_normal(3)
    bg0 = p.gyro_bias_rps * rng.standard_normal(3)
    sa = 1.0 + p.accel_scale_sigma * rng.standard_normal(3)
    sg = 1.0 + p.gyro_scale_sigma * rng.standard_normal(3)
    # figures set from outside replace the draws above (still drawn: streams unchanged)
    if p.gyro_bias0_rps is not None:
        bg0 = np.asarray(p.gyro_bias0_rps, float).copy()
    if p.accel_scale_error is not None:
        sa = 1.0 + np.asarray(p.accel_scale_error, float)
    if p.gyro_scale_error is not None:
        sg = 1.0 + np.asarray(p.gyro_scale_error, float)
    dt = 1.0 / p.rate_hz
    ba = ba0 + np.cumsum(p.accel_bias_rw_mps2_rt_s * math.sqrt(dt) * rng.standard_normal((n, 3)), 0)
    bg = bg0 + np.cumsum(p.gyro_bias_rw_rps_rt_s * math.sqrt(dt) * rng.standard_normal((n, 3)), 0)
    na = p.accel_noise_mps2 * rng.standard_normal((n, 3))
    ng = p.gyro_noise_rps * rng.standard_normal((n, 3))
    st = traj.at(t)
    r = rotmats_from_rpy(st.rpy)
    f_map = st.acc + np.array([0.0, 0.0, p.gravity_mps2])
    f_b = np.einsum("nji,nj->ni", r, f_map)
    accel = sa * f_b + ba + na
    gyro = sg * st.omega_b + bg + ng
    return ImuData(t, accel, gyro, ba0, bg0, sa - 1.0, sg - 1.0)


# =========================================================================== magnetometer
@dataclass(frozen=True)
class MagParams:
    """Smartphone magnetometer and the field it sits in (docs/simulator.md)."""

    rate_hz: float = 50.0
    jitter_s: float = 0.0015
    field_ut: float = 49.0
    inclination_deg: float = 64.0
    declination_deg: float = 3.5
    """Earth field of a central-European site: total intensity, dip (downwards), and
    declination (magnetic north is this far east of true north = map +y)."""
    noise_ut: float = 0.4
    hard_iron_ut: float = 1.5
    """Residual hard-iron offset sigma per axis after the phone's own calibration."""
    anomalies: bool = True
    """Include the building's dipoles and spatial texture."""
    core_m: float = 0.25
    """Dipole fields are regularised as if the source had this size (no singularity)."""
    anomaly_scale: float = 1.0
    """Factor on the building's dipoles and texture (the disturbance level; drawn per seed
    by sim/figures.py)."""


@dataclass(frozen=True)
class MagData:
    t: FloatArray
    field_t: FloatArray  # (n, 3) measured, tesla, base_link
    true_map_t: FloatArray  # (n, 3) the true field in map, tesla
    hard_iron_t: FloatArray


def earth_field(p: MagParams) -> FloatArray:
    """The Earth's field in map (east, north, up), tesla."""
    inc, dec = math.radians(p.inclination_deg), math.radians(p.declination_deg)
    f = p.field_ut * 1e-6
    return np.array(
        [f * math.cos(inc) * math.sin(dec), f * math.cos(inc) * math.cos(dec), -f * math.sin(inc)]
    )


def field_in_map(building: Building, pos: FloatArray, p: MagParams) -> FloatArray:
    """The true magnetic field (n, 3) in map at positions (n, 3): Earth + dipoles + texture."""
    earth = earth_field(p)
    b = np.zeros((len(pos), 3)) if p.anomaly_scale != 1.0 else np.tile(earth, (len(pos), 1))
    if not p.anomalies:
        return np.tile(earth, (len(pos), 1))
    for src in building.mag_sources:
        r = pos - np.asarray(src.position)
        m = np.asarray(src.moment_am2)
        r2 = np.einsum("ij,ij->i", r, r) + p.core_m**2
        rn = np.sqrt(r2)
        mr = r @ m
        # B = mu0/4pi (3 (m.r) r / |r|^5 - m / |r|^3)
        b += MU0_OVER_4PI * (
            3.0 * mr[:, None] * r / (rn**5)[:, None] - m[None, :] / (rn**3)[:, None]
        )
    tex = np.asarray(building.mag_texture).reshape(-1, 6)
    if len(tex):
        arg = pos[:, :2] @ tex[:, :2].T + tex[:, 2]
        b += np.cos(arg) @ tex[:, 3:6]
    if p.anomaly_scale != 1.0:
        b = earth + p.anomaly_scale * b
    return b


def mag_samples(
    traj: Trajectory, building: Building, p: MagParams, rng: np.random.Generator
) -> MagData:
    """B_b = R^T B_map(p) + hard iron + white noise."""
    t = sensor_times(traj.duration_s, p.rate_hz, p.jitter_s, rng)
    hard = p.hard_iron_ut * 1e-6 * rng.standard_normal(3)
    noise = p.noise_ut * 1e-6 * rng.standard_normal((len(t), 3))
    st = traj.at(t)
    b_map = field_in_map(building, st.pos, p)
    r = rotmats_from_rpy(st.rpy)
    b_body = np.einsum("nji,nj->ni", r, b_map) + hard + noise
    return MagData(t, b_body, b_map, hard)


# =========================================================================== camera
@dataclass(frozen=True)
class CameraParams:
    """The phone camera as the recording sees it (image formation: docs/camera_model.md)."""

    rate_hz: float = 5.0
    """Frames are the VIO frames closest to this rate (2-10 Hz)."""
    width: int = 640
    height: int = 480
    fx: float = 500.0
    fy: float = 500.0
    jpeg_quality: int = 80
    exposure_s: float = 0.01
    """Exposure time that turns the camera's motion into blur."""
    blur_depth_m: float = 2.0
    """Typical scene depth for the translational part of the blur."""

    def k(self) -> FloatArray:
        return np.array(
            [[self.fx, 0.0, self.width / 2.0], [0.0, self.fy, self.height / 2.0], [0.0, 0.0, 1.0]]
        )


def camera_frame_indices(n_vio: int, vio_rate_hz: float, cam_rate_hz: float) -> IntArray:
    """Indices of the VIO frames that are also camera frames (images share VIO stamps)."""
    stride = max(1, int(round(vio_rate_hz / cam_rate_hz)))
    return np.arange(0, n_vio, stride, dtype=np.int64)


def camera_poses(truth: Poses) -> tuple[FloatArray, FloatArray]:
    """(n, 3, 3) R_map_cam (optical frame into map) and (n, 3) camera centres."""
    r = rotmats_from_rpy(truth.rpy) @ R_BASE_CAMERA_DEFAULT
    return r, truth.pos.copy()


def motion_blur_px(truth: Poses, cam: CameraParams) -> FloatArray:
    """Streak length in pixels: (|rotation rate across the optical axis| + |velocity across
    it| / depth) * exposure * focal length."""
    w_cam = truth.omega_b @ R_BASE_CAMERA_DEFAULT  # = R_bc^T w_b
    r = rotmats_from_rpy(truth.rpy)
    v_b = np.einsum("nji,nj->ni", r, truth.vel)
    v_cam = v_b @ R_BASE_CAMERA_DEFAULT
    ang = np.hypot(w_cam[:, 0], w_cam[:, 1]) + np.hypot(v_cam[:, 0], v_cam[:, 1]) / cam.blur_depth_m
    return np.asarray(ang * cam.exposure_s * 0.5 * (cam.fx + cam.fy))
