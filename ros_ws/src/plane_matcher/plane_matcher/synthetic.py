"""Seeded synthetic floor plans and plane detections for the tests and the benchmark
(ROS-free, plain numpy). Nothing here is used by the node itself."""

from __future__ import annotations

import math

import numpy as np

from . import segments as sg
from .segments import FloatArray, Sim2


def room(x0: float, y0: float, w: float, h: float, door_side: int, door_at: float,
         door_w: float) -> list[tuple[float, float, float, float]]:
    """The four walls of an axis-aligned room, one of them (side 0..3: S, E, N, W) with a
    door gap of `door_w` starting `door_at` along it."""
    corners = [(x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h)]
    out = []
    for side in range(4):
        a = np.array(corners[side])
        b = np.array(corners[(side + 1) % 4])
        if side != door_side:
            out.append((float(a[0]), float(a[1]), float(b[0]), float(b[1])))
            continue
        length = float(np.linalg.norm(b - a))
        u = (b - a) / length
        s0 = min(max(door_at, 0.3), length - door_w - 0.3)
        p, q = a + s0 * u, a + (s0 + door_w) * u
        out.append((float(a[0]), float(a[1]), float(p[0]), float(p[1])))
        out.append((float(q[0]), float(q[1]), float(b[0]), float(b[1])))
    return out


def random_floor(rng: np.random.Generator, nx: int = 4, ny: int = 3, corridor_m: float = 2.5,
                 diagonal: bool = True) -> FloatArray:
    """An irregular office floor: `nx` x `ny` rooms of random sizes with doors onto
    corridors between them, pillars, and (if `diagonal`) a few oblique walls, so that no
    two places look the same."""
    segs: list[tuple[float, float, float, float]] = []
    y = 0.0
    for _j in range(ny):
        x = 0.0
        h = float(rng.uniform(3.0, 6.0))
        for _i in range(nx):
            w = float(rng.uniform(3.0, 7.0))
            side = int(rng.integers(0, 4))
            side_len = w if side in (0, 2) else h
            segs += room(x, y, w, h, side, float(rng.uniform(0.3, side_len - 1.2)),
                         float(rng.uniform(0.8, 1.2)))
            if rng.random() < 0.5:  # a pillar in the corridor east of the room
                px, py = x + w + corridor_m / 2, y + float(rng.uniform(0.5, h - 0.5))
                s = float(rng.uniform(0.4, 0.7))
                segs += room(px - s / 2, py - s / 2, s, s, -1, 0.0, 0.0)
            x += w + corridor_m
        y += h + corridor_m
    if diagonal:
        for _ in range(max(2, nx * ny // 3)):
            cx, cy = float(rng.uniform(0, x)), float(rng.uniform(0, y))
            ang = float(rng.uniform(0, math.pi))
            half = float(rng.uniform(0.6, 1.5))
            segs.append((cx - half * math.cos(ang), cy - half * math.sin(ang),
                         cx + half * math.cos(ang), cy + half * math.sin(ang)))
    return np.asarray(segs, dtype=np.float64)


def _inside_disc(a: FloatArray, b: FloatArray, dev: FloatArray, radius_m: float
                 ) -> tuple[FloatArray, float, float] | None:
    """The part of segment a-b within `radius_m` of `dev`: (unit direction u, s0, s1), the
    part being a + s u for s in [s0, s1] (s1 < s0 when the disc only meets the line
    outside the segment); None for a degenerate segment or a line that misses the disc.
    |a + s u - dev| <= r: s = -u.w +- sqrt((u.w)^2 - (|w|^2 - r^2)), w = a - dev."""
    length = float(np.hypot(*(b - a)))
    if length < 1e-9:
        return None
    u = (b - a) / length
    w = a - dev
    bq = float(u @ w)
    disc = bq * bq - (float(w @ w) - radius_m**2)
    if disc <= 0:
        return None
    return u, max(0.0, -bq - math.sqrt(disc)), min(length, -bq + math.sqrt(disc))


def observe(walls: FloatArray, device_xy: FloatArray, radius_m: float,
            rng: np.random.Generator, min_len_m: float = 0.5, partial: bool = True,
            keep: float = 1.0) -> FloatArray:
    """Map-frame detections of the walls within `radius_m` of the device: each wall's part
    inside the disc, cut to a random sub-interval if `partial`, kept with probability
    `keep`, at least `min_len_m` long."""
    out = []
    dev = np.asarray(device_xy, dtype=np.float64).reshape(2)
    for x1, y1, x2, y2 in np.asarray(walls, dtype=np.float64):
        a = np.array([x1, y1])
        inside = _inside_disc(a, np.array([x2, y2]), dev, radius_m)
        if inside is None:
            continue
        u, s0, s1 = inside
        if s1 - s0 < min_len_m or rng.random() > keep:
            continue
        if partial:
            span = s1 - s0
            take = float(rng.uniform(max(min_len_m, 0.5 * span), span))
            start = s0 + float(rng.uniform(0.0, span - take))
            s0, s1 = start, start + take
        p, q = a + s0 * u, a + s1 * u
        out.append((p[0], p[1], q[0], q[1]))
    return np.asarray(out, dtype=np.float64).reshape(-1, 4)


def perturb(segs: FloatArray, rng: np.random.Generator, endpoint_sigma_m: float = 0.0,
            angle_sigma_rad: float = 0.0) -> FloatArray:
    """Noisy copies: each segment rotated about its midpoint by N(0, angle_sigma) and each
    endpoint moved by N(0, endpoint_sigma) per axis."""
    s = sg.as_segments(segs).copy()
    if angle_sigma_rad > 0:
        mid = sg.midpoints(s)
        ang = rng.normal(0.0, angle_sigma_rad, s.shape[0])
        c, sn = np.cos(ang), np.sin(ang)
        for k in (0, 2):
            rx, ry = s[:, k] - mid[:, 0], s[:, k + 1] - mid[:, 1]
            s[:, k], s[:, k + 1] = mid[:, 0] + c * rx - sn * ry, mid[:, 1] + sn * rx + c * ry
    if endpoint_sigma_m > 0:
        s += rng.normal(0.0, endpoint_sigma_m, s.shape)
    return s


def spurious(center_xy: FloatArray, n: int, radius_m: float, rng: np.random.Generator
             ) -> FloatArray:
    """`n` random segments (0.5-1.5 m, any angle) within `radius_m` of a point: clutter
    and people that are not in the map."""
    c = np.asarray(center_xy, dtype=np.float64).reshape(2)
    r = radius_m * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * math.pi, n)
    mid = c + np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
    ang = rng.uniform(0, math.pi, n)
    half = rng.uniform(0.25, 0.75, n)
    d = np.stack([half * np.cos(ang), half * np.sin(ang)], axis=1)
    return np.hstack([mid - d, mid + d])


def to_odom(segs_map: FloatArray, map_from_odom: Sim2) -> FloatArray:
    """Map-frame segments expressed in odom: the inverse of p_map = T(p_odom)."""
    return map_from_odom.inverse().apply_segments(segs_map)


def grow_model(base: FloatArray, n_total: int, rng: np.random.Generator,
               margin_m: float = 30.0) -> FloatArray:
    """`base` plus random rooms (with doors and pillars) on a grid beside it, until the
    model has `n_total` segments: a large map whose extra parts are all different, for
    timing the matcher at size."""
    base = sg.as_segments(base)
    x_hi = float(max(base[:, 0].max(), base[:, 2].max())) + margin_m
    y_lo = float(min(base[:, 1].min(), base[:, 3].min()))
    segs = [base]
    count = base.shape[0]
    cols = max(1, int(math.sqrt(max(n_total - count, 1) / 5.0)))
    k = 0
    while count < n_total:
        gx, gy = k % cols, k // cols
        w, h = float(rng.uniform(3, 8)), float(rng.uniform(3, 8))
        x0 = x_hi + gx * 10.0 + float(rng.uniform(0, 1.5))
        y0 = y_lo + gy * 10.0 + float(rng.uniform(0, 1.5))
        side = int(rng.integers(0, 4))
        side_len = w if side in (0, 2) else h
        r = room(x0, y0, w, h, side, float(rng.uniform(0.3, side_len - 1.2)), 0.9)
        if rng.random() < 0.3:
            px, py = x0 + w + 1.0, y0 + float(rng.uniform(0.5, h - 0.5))
            r += room(px - 0.25, py - 0.25, 0.5, 0.5, -1, 0.0, 0.0)
        segs.append(np.asarray(r, dtype=np.float64))
        count += len(r)
        k += 1
    return np.vstack(segs)[:n_total]


def corridor_floor() -> tuple[FloatArray, FloatArray]:
    """A deterministic test floor and a route through it: an L-shaped corridor 2.4 m wide
    (east 30 m, then north 16 m) with rooms of different widths on both sides, door gaps,
    pillars and a few oblique walls, so that no two places along the route look alike.
    Returns (walls (N, 4), route waypoints (K, 2))."""
    segs: list[tuple[float, float, float, float]] = []
    # south side of the east corridor (y = 0), rooms below, doors at irregular places
    xs = [0.0, 4.0, 9.5, 13.0, 19.5, 24.0, 30.0]
    for i, (a, b) in enumerate(zip(xs[:-1], xs[1:])):
        d = a + 0.6 + 0.35 * (i % 3)
        segs += [(a, 0.0, d, 0.0), (d + 0.9, 0.0, b, 0.0), (b, 0.0, b, -4.0 - 0.5 * (i % 2))]
    segs.append((0.0, 0.0, 0.0, 2.4))
    # north side of the east corridor (y = 2.4) up to x = 27.6
    xn = [0.0, 6.0, 11.0, 18.0, 21.5, 27.6]
    for i, (a, b) in enumerate(zip(xn[:-1], xn[1:])):
        d = b - 1.4 - 0.3 * (i % 2)
        segs += [(a, 2.4, d, 2.4), (d + 0.9, 2.4, b, 2.4), (a, 2.4, a, 6.0 + i % 3)]
    # the north corridor: x in [27.6, 30], y in [2.4, 18]
    segs += [(27.6, 2.4, 27.6, 7.0), (27.6, 8.0, 27.6, 13.5), (27.6, 14.6, 27.6, 18.0)]
    segs += [(30.0, 0.0, 30.0, 5.5), (30.0, 6.5, 30.0, 11.0), (30.0, 12.2, 30.0, 18.0)]
    segs += [(27.6, 18.0, 30.0, 18.0), (30.0, 5.5, 33.0, 5.5), (30.0, 11.0, 33.5, 11.0)]
    segs += [(24.0, 7.0, 27.6, 7.0), (23.0, 13.5, 27.6, 13.5)]
    # pillars and oblique walls
    segs += room(14.6, 1.9, 0.5, 0.5, -1, 0.0, 0.0)
    segs += room(29.5, 9.0, 0.5, 0.5, -1, 0.0, 0.0)
    segs += [(7.0, 2.4, 8.2, 3.6), (29.1, 15.0, 30.0, 15.7), (21.0, 0.0, 22.0, -1.2)]
    route = np.array([[1.5, 1.2], [28.8, 1.2], [28.8, 17.0]])
    return np.asarray(segs, dtype=np.float64), route


class Walk:
    """A simulated walk along a route with drifting VIO and plane detections: what the
    tests and the examples feed the matcher. Arrays per VIO frame k: `t_s`, `truth` (x, y,
    yaw in map), `odom` (x, y, yaw in odom), `map_from_odom` (the true transform at k);
    `planes`: (frame index, [(plane id, segment in odom)]) at the planes rate, every
    visible wall re-published (ADD) with its current footprint."""

    def __init__(self, walls: FloatArray, route: FloatArray, rng: np.random.Generator,
                 start: Sim2, speed_mps: float = 1.0, vio_rate_hz: float = 10.0,
                 planes_rate_hz: float = 2.0, radius_m: float = 5.0,
                 yaw_drift_dps: float = 0.05, drift_per_m: float = 0.01,
                 endpoint_sigma_m: float = 0.01, angle_sigma_rad: float = 0.003) -> None:
        route = np.asarray(route, dtype=np.float64)
        seg_len = np.linalg.norm(np.diff(route, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        n = int(cum[-1] / speed_mps * vio_rate_hz) + 1
        self.t_s = np.arange(n) / vio_rate_hz
        s = np.minimum(self.t_s * speed_mps, cum[-1])
        x = np.interp(s, cum, route[:, 0])
        y = np.interp(s, cum, route[:, 1])
        k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg_len) - 1)
        d = route[k + 1] - route[k]
        yaw = np.arctan2(d[:, 1], d[:, 0])
        self.truth = np.stack([x, y, yaw], axis=1)
        self.map_from_odom: list[Sim2] = []
        odom = np.zeros((n, 3))
        for i in range(n):
            # drift: the odom frame turns slowly and slides with the distance walked
            dt = Sim2(1.0, math.radians(yaw_drift_dps) * self.t_s[i],
                      drift_per_m * s[i], -0.5 * drift_per_m * s[i])
            t_mo = start.compose(dt)
            self.map_from_odom.append(t_mo)
            p = t_mo.inverse().apply(self.truth[i:i + 1, :2])[0]
            odom[i] = (p[0], p[1], float(np.arctan2(np.sin(yaw[i] - t_mo.yaw_rad),
                                                    np.cos(yaw[i] - t_mo.yaw_rad))))
        self.odom = odom
        self.planes: list[tuple[int, list[tuple[int, tuple[float, float, float, float]]]]] = []
        every = max(1, int(round(vio_rate_hz / planes_rate_hz)))
        for i in range(0, n, every):
            seen = _visible(walls, self.truth[i, :2], radius_m)
            ups = []
            for wid, seg in seen:
                noisy = perturb(np.asarray([seg]), rng, endpoint_sigma_m, angle_sigma_rad)
                so = to_odom(noisy, self.map_from_odom[i])[0]
                ups.append((wid, (float(so[0]), float(so[1]), float(so[2]), float(so[3]))))
            self.planes.append((i, ups))


def _visible(walls: FloatArray, dev: FloatArray, radius_m: float
             ) -> list[tuple[int, tuple[float, float, float, float]]]:
    """The part of each wall within `radius_m` of `dev` (at least 0.5 m of it)."""
    out = []
    for wid, (x1, y1, x2, y2) in enumerate(np.asarray(walls, dtype=np.float64)):
        a = np.array([x1, y1])
        inside = _inside_disc(a, np.array([x2, y2]), dev, radius_m)
        if inside is None:
            continue
        u, s0, s1 = inside
        if s1 - s0 >= 0.5:
            p, q = a + s0 * u, a + s1 * u
            out.append((wid, (float(p[0]), float(p[1]), float(q[0]), float(q[1]))))
    return out


def symmetric_floor() -> tuple[FloatArray, FloatArray, Sim2]:
    """A building the planes cannot place: `corridor_floor` and its copy turned by 180 deg
    about the end of its north corridor, joined there into one Z-shaped corridor (east
    30 m, north 31 m, east 30 m) with the rooms on both sides. Every place has a twin under
    the half turn `twin`, so a walk's planes fit the true transform and `twin` composed
    with it equally well. Returns (walls, the route of `corridor_floor`, twin)."""
    walls, route = corridor_floor()
    end = np.array([27.6, 18.0, 30.0, 18.0])  # the end wall becomes the join
    walls = walls[~np.all(np.isclose(walls, end), axis=1)]
    twin = Sim2(1.0, math.pi, 2 * 28.8, 2 * 18.0)  # p -> 2 C - p, C = (28.8, 18.0)
    return np.vstack([walls, twin.apply_segments(walls)]), route, twin
