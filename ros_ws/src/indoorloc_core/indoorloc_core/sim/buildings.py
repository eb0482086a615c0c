"""Scenario buildings of the simulator: floor plans, markers, routes, checkpoints.

A `Building` is everything about a place that does not change between recordings: the wall
segments of its floor plan (the map, `map` frame: x east, y north, metres), the AprilTag
markers on its walls, the walking route with its surveyed checkpoints, the vertical planes
that stand in it but are not in the plan (furniture, doors standing open) and the steel and
electrical objects that disturb the magnetic field. Every number here is fixed: two seeds
of one scenario walk through the same building.

Walls are built from straight runs with features (door recesses, engaged pillars, gaps for
side openings) so that the plan looks like a real corridor: long repetitive stretches, but
no 180-degree symmetry (except `corridor_symmetric`, built to have it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..mapsrc import MarkerSpec

FloatArray = NDArray[np.float64]

MARKER_HEIGHT_M = 1.5
"""Height of the tag centres above the floor."""
MARKER_WALL_OFFSET_M = 0.002
"""Tags are printed on paper: their face sits this far in front of the wall."""
MU0_OVER_4PI = 1e-7
"""Magnetic constant / (4 pi) in T m / A."""


@dataclass(frozen=True)
class Feature:
    """A feature of a straight wall run, `at_m` metres from the run's start.

    kind "recess": the wall steps back (away from the corridor) by `depth_m` over `width_m`
    (a door niche); "pillar": it steps forward into the corridor (an engaged pillar);
    "gap": no wall over `width_m` (an opening; its side walls are added separately)."""

    kind: str
    at_m: float
    width_m: float
    depth_m: float = 0.0


@dataclass(frozen=True)
class MagSource:
    """A magnetic disturbance modelled as a point dipole at `position` (map, m).

    `moment_am2` is the dipole moment in A m^2; `label` says what it stands for."""

    label: str
    position: tuple[float, float, float]
    moment_am2: tuple[float, float, float]


@dataclass(frozen=True)
class Building:
    """A scenario building; arrays are read-only by convention."""

    name: str
    description: str
    walls: FloatArray
    """(N, 4) wall segments x1, y1, x2, y2 in `map`: the floor plan written to walls.csv."""
    markers: tuple[MarkerSpec, ...]
    route: FloatArray
    """(M, 2) waypoints of the walking route's centreline."""
    route_closed: bool
    """True if the route is a loop (its last waypoint joins the first)."""
    checkpoint_s: FloatArray
    """(K,) arc positions (m along the centreline from the first waypoint) of the surveyed
    checkpoints in walking order; for a loop they cover one lap and exclude the lap's end."""
    clutter: FloatArray
    """(C, 4) vertical planes present in the building but not in the plan."""
    clutter_labels: tuple[str, ...]
    mag_sources: tuple[MagSource, ...]
    mag_texture: FloatArray
    """(T, 6) rows (kx, ky, phase, bx, by, bz): the weak spatially varying field of rebar and
    wiring, sum of b * cos(k . p + phase), k in rad/m, b in tesla."""
    texture_seed: int
    """Seed of the building's look for the frame renderer (lights, wall albedos)."""
    corner_radius_m: float = 0.85
    """Radius of the arcs the walker follows around the route's corners."""
    route_length_m: float = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "route_length_m", polyline_length(self.route, self.route_closed))

    @property
    def checkpoints(self) -> FloatArray:
        """(K, 2) surveyed checkpoint positions in `map`."""
        return point_at(self.route, self.route_closed, self.checkpoint_s)


# --------------------------------------------------------------------------- geometry helpers
def polyline_length(points: FloatArray, closed: bool) -> float:
    """Length of a polyline (closed: including the segment back to the start)."""
    p = np.asarray(points, float)
    if closed:
        p = np.vstack([p, p[:1]])
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def _cumulative(points: FloatArray, closed: bool) -> tuple[FloatArray, FloatArray]:
    p = np.asarray(points, float)
    if closed:
        p = np.vstack([p, p[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    return p, s


def point_at(points: FloatArray, closed: bool, s: FloatArray | float) -> FloatArray:
    """Points at arc positions `s` along a polyline (wrapped for a closed one)."""
    p, cum = _cumulative(points, closed)
    ss = np.atleast_1d(np.asarray(s, float))
    if closed:
        ss = np.mod(ss, cum[-1])
    ss = np.clip(ss, 0.0, cum[-1])
    return np.stack([np.interp(ss, cum, p[:, 0]), np.interp(ss, cum, p[:, 1])], axis=1)


def corner_arc_positions(points: FloatArray, closed: bool) -> FloatArray:
    """Arc positions of the polyline's interior vertices (its corners)."""
    _, cum = _cumulative(points, closed)
    return cum[:-1].copy() if closed else cum[1:-1].copy()


def arc_positions_of(
    points: FloatArray, closed: bool, targets: Sequence[Sequence[float]]
) -> FloatArray:
    """Arc positions of `targets` taken in order along a (possibly self-overlapping) route:
    each target is matched to the first point of the route at or after the previous match
    that lies within 1 cm of it."""
    p, cum = _cumulative(points, closed)
    out: list[float] = []
    s_prev = -1e-9
    for tx, ty in targets:
        best = None
        for i in range(len(p) - 1):
            a, b = p[i], p[i + 1]
            d = b - a
            length = float(np.hypot(*d))
            u = float(np.clip(np.dot(np.array([tx, ty]) - a, d) / (length * length), 0.0, 1.0))
            s = cum[i] + u * length
            if s < s_prev - 1e-6:
                continue
            if float(np.hypot(*(a + u * d - (tx, ty)))) < 0.01:
                best = s
                break
        if best is None:
            raise ValueError(f"checkpoint ({tx}, {ty}) is not on the route after s={s_prev:.2f}")
        out.append(best)
        s_prev = best
    return np.asarray(out)


def wall_run(
    a: Sequence[float], b: Sequence[float], n_in: Sequence[float], features: Sequence[Feature] = ()
) -> list[tuple[float, float, float, float]]:
    """Segments of a straight wall from `a` to `b` whose corridor side is the unit normal
    `n_in`, with its features (see `Feature`)."""
    pa, pb, n = np.asarray(a, float), np.asarray(b, float), np.asarray(n_in, float)
    length = float(np.linalg.norm(pb - pa))
    d = (pb - pa) / length

    def p(s: float, off: float = 0.0) -> tuple[float, float]:
        q = pa + s * d + off * n
        return (float(q[0]), float(q[1]))

    segs: list[tuple[float, float, float, float]] = []
    cursor = 0.0
    for f in sorted(features, key=lambda f: f.at_m):
        if f.at_m < cursor - 1e-9 or f.at_m + f.width_m > length + 1e-9:
            raise ValueError(f"wall feature {f} overlaps another or leaves the run")
        if f.at_m > cursor:
            segs.append((*p(cursor), *p(f.at_m)))
        if f.kind in ("recess", "pillar"):
            off = -f.depth_m if f.kind == "recess" else f.depth_m
            e = f.at_m + f.width_m
            segs += [
                (*p(f.at_m), *p(f.at_m, off)),
                (*p(f.at_m, off), *p(e, off)),
                (*p(e, off), *p(e)),
            ]
        elif f.kind != "gap":
            raise ValueError(f"unknown wall feature kind {f.kind!r}")
        cursor = f.at_m + f.width_m
    if cursor < length:
        segs.append((*p(cursor), *p(length)))
    return segs


def polyline_walls(points: Sequence[Sequence[float]]) -> list[tuple[float, float, float, float]]:
    """Segments joining consecutive points (an open polyline of plain wall)."""
    return [
        (float(a[0]), float(a[1]), float(b[0]), float(b[1]))
        for a, b in zip(points[:-1], points[1:])
    ]


def box(cx: float, cy: float, size_m: float) -> list[tuple[float, float, float, float]]:
    """The four faces of a free-standing square pillar centred at (cx, cy)."""
    h = size_m / 2.0
    c = [(cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)]
    return polyline_walls([*c, c[0]])


def marker_on(
    tag_id: int,
    a: Sequence[float],
    b: Sequence[float],
    n_in: Sequence[float],
    at_m: float,
    size_m: float,
) -> MarkerSpec:
    """A tag on the wall run a->b, `at_m` from a, facing the corridor (normal `n_in`)."""
    pa, pb, n = np.asarray(a, float), np.asarray(b, float), np.asarray(n_in, float)
    d = (pb - pa) / float(np.linalg.norm(pb - pa))
    c = pa + at_m * d + MARKER_WALL_OFFSET_M * n
    yaw = math.degrees(math.atan2(n[1], n[0]))
    return MarkerSpec(tag_id, float(c[0]), float(c[1]), MARKER_HEIGHT_M, round(yaw, 6), size_m)


def dipole(
    label: str, x: float, y: float, z: float, b_ut: float, at_m: float, direction: Sequence[float]
) -> MagSource:
    """A dipole whose on-axis field is `b_ut` microtesla at distance `at_m`:
    |B| = 2 (mu0 / 4 pi) |m| / r^3, so |m| = b r^3 / (2e-7)."""
    u = np.asarray(direction, float)
    u = u / float(np.linalg.norm(u))
    m = b_ut * 1e-6 * at_m**3 / (2.0 * MU0_OVER_4PI)
    return MagSource(label, (x, y, z), (float(m * u[0]), float(m * u[1]), float(m * u[2])))


def _texture(seed: int, n: int = 8, rms_t: float = 1.5e-6) -> FloatArray:
    """A fixed weak spatial field: `n` plane waves of wavelength 1.5-6 m, total rms `rms_t`."""
    rng = np.random.default_rng(seed)
    lam = rng.uniform(1.5, 6.0, n)
    ang = rng.uniform(0.0, 2.0 * math.pi, n)
    k = np.stack([np.cos(ang), np.sin(ang)], 1) * (2.0 * math.pi / lam)[:, None]
    phase = rng.uniform(0.0, 2.0 * math.pi, n)
    b = rng.normal(0.0, 1.0, (n, 3))
    b *= rms_t / math.sqrt(float(np.sum(b**2)) / 2.0)  # a cosine has mean square 1/2
    return np.column_stack([k, phase, b])


def _dirs(seed: int, n: int) -> FloatArray:
    """Fixed dipole directions: mostly vertical (steel magnetised by the Earth's downward
    field, columns standing upright) with a random horizontal part."""
    rng = np.random.default_rng(seed)
    v = rng.normal(0.0, 0.6, (n, 3))
    v[:, 2] -= 1.0
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _arr(segs: Sequence[Sequence[float]]) -> FloatArray:
    return np.asarray(segs, dtype=np.float64).reshape(-1, 4)


# --------------------------------------------------------------------------- corridor loop
CORRIDOR_WIDTH_M = 3.2
CORRIDOR_OUTER = (45.0, 15.0)
CHECKPOINT_SPACING_M = 3.35
CHECKPOINT_COUNT = 32


def _door_niche(x: float) -> Feature:
    """A door niche of the corridor buildings: 1.0 m wide, 0.2 m deep, centred at x."""
    return Feature("recess", x, 1.0, 0.2)


def _pillar(x: float) -> Feature:
    """An engaged pillar of the corridor buildings: 0.5 m wide, 0.3 m deep, centred at x."""
    return Feature("pillar", x, 0.5, 0.3)


def corridor_loop() -> Building:
    """The seed paper's closed-loop corridor: a 3.2 m wide ring around a block of rooms,
    45 m x 15 m overall, whose centreline loop is 107.2 m = 32 checkpoints x 3.35 m.

    The south and north corridors repeat door niches every 6.5 m (an honest test for a
    plane matcher); a stair opening on the south side, an elevator lobby on the north side,
    an exit vestibule in the west, a small lobby into the block in the east, a few engaged
    pillars and irregular niche positions break the 180-degree symmetry."""
    w = CORRIDOR_WIDTH_M
    ox, oy = CORRIDOR_OUTER
    ix0, iy0, ix1, iy1 = w, w, ox - w, oy - w  # inner block
    rec, pil = _door_niche, _pillar

    segs: list[tuple[float, float, float, float]] = []
    # outer south wall, corridor to the north (+y); distances from x = 0
    segs += wall_run(
        (0, 0),
        (ox, 0),
        (0, 1),
        [
            rec(4.5),
            pil(8.75),
            rec(11.0),
            rec(17.5),
            Feature("gap", 24.0, 2.0),
            rec(30.5),
            pil(34.25),
            rec(37.0),
        ],
    )
    segs += polyline_walls([(24.0, 0.0), (24.0, -4.0), (26.0, -4.0), (26.0, 0.0)])  # stairs
    # outer north wall, corridor to the south; distances from x = 0
    segs += wall_run(
        (0, oy),
        (ox, oy),
        (0, -1),
        [
            rec(3.0),
            rec(9.5),
            pil(13.0),
            rec(16.0),
            Feature("recess", 20.5, 4.0, 1.5),
            pil(26.5),
            rec(29.0),
            rec(35.5),
            rec(42.0),
        ],
    )
    # outer west wall with the exit vestibule; distances from y = 0
    segs += wall_run((0, 0), (0, oy), (1, 0), [Feature("gap", 6.5, 1.6)])
    segs += polyline_walls([(0.0, 6.5), (-2.0, 6.5), (-2.0, 8.1), (0.0, 8.1)])
    # outer east wall; distances from y = 0
    segs += wall_run((ox, 0), (ox, oy), (-1, 0), [rec(5.0), pil(10.5)])
    # inner block, south face (corridor to the south); distances from x = 3.2
    segs += wall_run(
        (ix0, iy0),
        (ix1, iy0),
        (0, -1),
        [
            rec(7.0),
            rec(13.5),
            Feature("gap", 19.5, 1.8),
            rec(26.5),
            rec(33.0),
        ],
    )
    segs += polyline_walls([(22.7, iy0), (22.7, 6.4), (24.5, 6.4), (24.5, iy0)])
    # inner block, north face (corridor to the north)
    segs += wall_run(
        (ix0, iy1),
        (ix1, iy1),
        (0, 1),
        [
            rec(4.8),
            rec(11.3),
            rec(17.8),
            pil(24.3),
            rec(30.8),
        ],
    )
    # inner block, west face: one long plain wall
    segs += wall_run((ix0, iy0), (ix0, iy1), (-1, 0))
    # inner block, east face with a small lobby into the block
    segs += wall_run((ix1, iy0), (ix1, iy1), (1, 0), [Feature("gap", 3.3, 1.6)])
    segs += polyline_walls([(ix1, 6.5), (39.0, 6.5), (39.0, 8.1), (ix1, 8.1)])

    markers = (
        marker_on(0, (0, 0), (ox, 0), (0, 1), 2.5, 0.25),
        marker_on(1, (0, 0), (ox, 0), (0, 1), 14.6, 0.20),
        marker_on(2, (0, 0), (ox, 0), (0, 1), 28.0, 0.30),
        marker_on(3, (ox, 0), (ox, oy), (-1, 0), 2.5, 0.25),
        marker_on(4, (0, oy), (ox, oy), (0, -1), 40.0, 0.25),
        marker_on(5, (0, oy), (ox, oy), (0, -1), 19.0, 0.20),
        marker_on(6, (0, oy), (ox, oy), (0, -1), 6.0, 0.30),
        marker_on(7, (0, 0), (0, oy), (1, 0), 11.5, 0.25),
        marker_on(8, (ix0, iy0), (ix1, iy0), (0, -1), 27.0 - ix0, 0.25),
        marker_on(9, (ix0, iy1), (ix1, iy1), (0, 1), 17.5 - ix0, 0.20),
        marker_on(10, (ix1, iy0), (ix1, iy1), (1, 0), 10.0 - iy0, 0.25),
        marker_on(11, (ix0, iy0), (ix0, iy1), (-1, 0), 5.0 - iy0, 0.30),
    )
    clutter = _arr(
        [
            (20.0, 0.45, 21.2, 0.45),  # filing cabinet against the south wall
            (37.0, 14.2, 37.9, 14.2),  # vending machine front
            (30.5, -0.2, 30.5, 0.7),  # door standing open into the corridor
            (17.7, 3.4, 17.7, 2.5),  # door of a block room standing open
            (0.5, 3.0, 0.5, 4.2),  # whiteboard on wheels
        ]
    )
    labels = ("filing cabinet", "vending machine", "open door", "open door", "whiteboard")

    h = w / 2.0
    route = np.array([[h, h], [ox - h, h], [ox - h, oy - h], [h, oy - h]])
    # corners at arc 0, 41.8, 53.6, 95.4 = phases 0 and 1.6 (mod 3.35): checkpoints at phase
    # 2.475 stay >= 0.875 m from every corner; the first one is on the south corridor
    s0 = 2.475 + 3 * CHECKPOINT_SPACING_M
    cps = np.mod(s0 + CHECKPOINT_SPACING_M * np.arange(CHECKPOINT_COUNT), 107.2)

    dirs = _dirs(101, 10)
    mag = (
        dipole("steel pillar", 9.0, 0.15, 1.2, 12.0, 1.4, dirs[0]),
        dipole("steel pillar", 34.5, 0.15, 1.2, 12.0, 1.4, dirs[1]),
        dipole("steel pillar", 13.25, 14.85, 1.2, 10.0, 1.4, dirs[2]),
        dipole("steel pillar", 26.75, 14.85, 1.2, 14.0, 1.4, dirs[3]),
        dipole("steel pillar", 44.85, 10.75, 1.2, 10.0, 1.4, dirs[4]),
        dipole("steel pillar", 27.75, 11.95, 1.2, 12.0, 1.4, dirs[5]),
        dipole("elevator", 22.5, 16.3, 1.2, 30.0, 3.0, dirs[6]),
        dipole("stair steel", 25.0, -1.0, 0.8, 8.0, 2.5, dirs[7]),
        dipole("electrical cabinet", 3.2, 9.0, 1.0, 9.0, 1.4, dirs[8]),
        dipole("radiator", 0.1, 12.5, 0.5, 6.0, 1.4, dirs[9]),
    )
    return Building(
        name="corridor_loop",
        description="closed-loop corridor 45 m x 15 m, 3.2 m wide, 32 checkpoints 3.35 m apart",
        walls=_arr(segs),
        markers=markers,
        route=route,
        route_closed=True,
        checkpoint_s=cps,
        clutter=clutter,
        clutter_labels=labels,
        mag_sources=mag,
        mag_texture=_texture(102),
        texture_seed=103,
    )


# --------------------------------------------------------------------------- office floor
def office() -> Building:
    """An L-shaped office floor: a 2.4 m corridor with rooms on both sides running east, a
    corridor north along the east wing, a corridor west across the north wing and an open
    area with pillars in between. The route is a lollipop: east along the main corridor,
    north, west, south through the open area and back west along the main corridor to the
    start (about 101 m, 17 checkpoints about 5 m apart)."""
    segs: list[tuple[float, float, float, float]] = []

    def gap(at: float, width: float = 0.9) -> Feature:
        return Feature("gap", at, width)

    # main corridor A: y in [0, 2.4], x in [0, 32.4]; south rooms y in [-5, 0]
    segs += wall_run(
        (0, 0),
        (32.4, 0),
        (0, 1),
        [
            gap(2.0),
            gap(7.0),
            Feature("recess", 9.3, 0.6, 0.2),
            gap(12.0),
            gap(17.0),
            gap(22.0),
            gap(27.0),
        ],
    )
    for x in (5.0, 10.0, 15.0, 20.0, 25.0, 30.0):
        segs.append((x, 0.0, x, -5.0))
    segs += polyline_walls([(0.0, 2.4), (0.0, -5.0), (32.4, -5.0), (32.4, 0.0)])
    # north rooms x in [0, 16], y in [2.4, 7.4]
    segs += wall_run((0, 2.4), (16.0, 2.4), (0, -1), [gap(1.5), gap(5.5), gap(9.5), gap(13.5)])
    for x in (4.0, 8.0, 12.0):
        segs.append((x, 2.4, x, 7.4))
    segs += polyline_walls([(0.0, 2.4), (0.0, 7.4), (16.0, 7.4)])
    # west wall of the open area and of the passage north of it: x = 16, y in [2.4, 23.4]
    segs += wall_run((16.0, 2.4), (16.0, 23.4), (1, 0), [Feature("recess", 8.0, 1.2, 0.3)])
    # open area x in [16, 30], y in [2.4, 16.8]: pillars and its north wall
    for cx, cy in ((20.0, 6.5), (25.0, 6.5), (20.0, 12.0), (25.0, 12.0)):
        segs += box(cx, cy, 0.5)
    segs += wall_run((18.6, 16.8), (30.0, 16.8), (0, -1))
    # wall between the open area and corridor B (x = 30), with a wide opening
    segs += wall_run((30.0, 2.4), (30.0, 21.0), (1, 0), [gap(5.6, 2.0)])
    # corridor B east wall x = 32.4, y in [0, 23.4]; east rooms x in [32.4, 37.4]
    segs += wall_run((32.4, 0.0), (32.4, 23.4), (-1, 0), [gap(3.0), gap(8.0), gap(13.0), gap(18.0)])
    for y in (5.5, 10.5, 15.5, 20.5):
        segs.append((32.4, y, 37.4, y))
    segs += polyline_walls([(32.4, 0.0), (37.4, 0.0), (37.4, 23.4), (32.4, 23.4)])
    # passage x in [16, 18.6], y in [16.8, 21]; meeting rooms x in [18.6, 30], y in [16.8, 21]
    segs += wall_run((18.6, 16.8), (18.6, 21.0), (-1, 0))
    segs.append((24.0, 16.8, 24.0, 21.0))
    # corridor D: y in [21, 23.4], x in [16, 32.4]; north rooms y in [23.4, 28]
    segs += wall_run((18.6, 21.0), (30.0, 21.0), (0, 1), [gap(2.4), gap(7.4)])
    segs += wall_run((16.0, 23.4), (32.4, 23.4), (0, -1), [gap(3.0), gap(8.0), gap(12.0)])
    for x in (21.5, 26.5):
        segs.append((x, 23.4, x, 28.0))
    segs += polyline_walls([(16.0, 23.4), (16.0, 28.0), (32.4, 28.0), (32.4, 23.4)])

    markers = (
        marker_on(20, (0, 0), (32.4, 0), (0, 1), 4.0, 0.25),
        marker_on(21, (0, 2.4), (16.0, 2.4), (0, -1), 7.5, 0.20),
        marker_on(22, (0, 0), (32.4, 0), (0, 1), 19.0, 0.25),
        marker_on(23, (32.4, 0), (32.4, 23.4), (-1, 0), 1.5, 0.30),
        marker_on(24, (32.4, 0), (32.4, 23.4), (-1, 0), 10.5, 0.25),
        marker_on(25, (16.0, 23.4), (32.4, 23.4), (0, -1), 14.5, 0.25),
        marker_on(26, (18.6, 21.0), (30.0, 21.0), (0, 1), 4.5, 0.20),
        marker_on(27, (16.0, 2.4), (16.0, 23.4), (1, 0), 11.5, 0.30),
        marker_on(28, (16.0, 2.4), (16.0, 23.4), (1, 0), 16.5, 0.25),
        marker_on(29, (0.0, -5.0), (0.0, 2.4), (1, 0), 6.2, 0.25),
    )
    clutter = _arr(
        [
            (21.0, 9.0, 24.0, 9.0),  # desk partition screens in the open area
            (21.0, 9.0, 21.0, 10.2),
            (26.5, 4.0, 28.5, 4.0),  # cupboard row
            (2.9, 0.0, 2.9, -0.9),  # office door standing open into its room
            (32.4, 13.9, 33.3, 13.9),  # door of an east room standing open
            (23.0, 14.5, 24.2, 15.3),  # mobile whiteboard, angled
        ]
    )
    labels = ("desk screen", "desk screen", "cupboards", "open door", "open door", "whiteboard")
    route = np.array([[1.5, 1.2], [31.2, 1.2], [31.2, 22.2], [17.3, 22.2], [17.3, 1.2], [1.5, 1.2]])
    targets = [
        (1.5, 1.2),
        (6.0, 1.2),
        (11.0, 1.2),
        (16.0, 1.2),
        (21.0, 1.2),
        (26.0, 1.2),
        (31.2, 6.0),
        (31.2, 11.0),
        (31.2, 16.0),
        (27.0, 22.2),
        (22.0, 22.2),
        (17.3, 17.0),
        (17.3, 12.0),
        (17.3, 7.0),
        (11.0, 1.2),
        (6.0, 1.2),
        (1.5, 1.2),
    ]
    cps = arc_positions_of(route, False, targets)
    dirs = _dirs(201, 8)
    mag = (
        dipole("steel pillar", 20.0, 6.5, 1.2, 15.0, 1.5, dirs[0]),
        dipole("steel pillar", 25.0, 6.5, 1.2, 15.0, 1.5, dirs[1]),
        dipole("steel pillar", 20.0, 12.0, 1.2, 12.0, 1.5, dirs[2]),
        dipole("steel pillar", 25.0, 12.0, 1.2, 18.0, 1.5, dirs[3]),
        dipole("server rack", 34.0, 12.0, 1.0, 20.0, 2.5, dirs[4]),
        dipole("radiator", 8.0, -4.9, 0.5, 6.0, 2.0, dirs[5]),
        dipole("printer", 16.2, 8.6, 0.9, 8.0, 1.2, dirs[6]),
        dipole("fire door frame", 17.3, 21.0, 1.0, 6.0, 1.2, dirs[7]),
    )
    return Building(
        name="office",
        description="L-shaped office floor: corridor with rooms, east and north wings, open "
        "area with pillars; lollipop route of about 101 m, 17 checkpoints",
        walls=_arr(segs),
        markers=markers,
        route=route,
        route_closed=False,
        checkpoint_s=cps,
        clutter=clutter,
        clutter_labels=labels,
        mag_sources=mag,
        mag_texture=_texture(202),
        texture_seed=203,
        corner_radius_m=1.0,
    )


# --------------------------------------------------------------------------- symmetric corridor
SYM_OUTER = (40.0, 16.0)
SYM_WIDTH_M = 3.0
SYM_CHECKPOINT_SPACING_M = 3.125
SYM_CHECKPOINT_COUNT = 32


def half_turn(segs: FloatArray, centre: Sequence[float]) -> FloatArray:
    """Segments (N, 4) rotated by 180 degrees about `centre` (p -> 2 c - p)."""
    s = np.asarray(segs, float).reshape(-1, 4)
    cx, cy = float(centre[0]), float(centre[1])
    return np.column_stack([2 * cx - s[:, 0], 2 * cy - s[:, 1], 2 * cx - s[:, 2], 2 * cy - s[:, 3]])


def corridor_symmetric() -> Building:
    """A closed corridor that maps onto itself under a half turn about its centre: a 3.0 m
    wide ring around a block of rooms, 40 m x 16 m overall, centreline loop 2 x (37 + 13) =
    100 m = 32 checkpoints x 3.125 m, no markers.

    Half of the plan (the south and west walls of the ring and of the block, with door
    niches, pillars, a stair opening, an exit vestibule and a side passage) is drawn and the
    other half is its copy turned by 180 degrees about (20, 8), so every wall, niche and
    opening has a twin and a plane matcher cannot tell a pose from its twin from the walls
    alone. The clutter (furniture not in the plan) and the magnetic disturbances come in
    twin pairs too; only the Earth's magnetic field (fixed in `map`) and the walker's start
    tell the twins apart."""
    w = SYM_WIDTH_M
    ox, oy = SYM_OUTER
    centre = (ox / 2.0, oy / 2.0)
    ix0, iy0, ix1 = w, w, ox - w  # inner block x in [3, 37], y in [3, 13]
    iy1 = oy - w

    rec, pil = _door_niche, _pillar

    half: list[tuple[float, float, float, float]] = []
    # outer south wall (its twin: the outer north wall); distances from x = 0
    half += wall_run(
        (0, 0),
        (ox, 0),
        (0, 1),
        [rec(4.0), pil(8.5), rec(10.5), rec(17.0), Feature("gap", 23.0, 2.0), rec(29.5), rec(34.0)],
    )
    half += polyline_walls([(23.0, 0.0), (23.0, -3.5), (25.0, -3.5), (25.0, 0.0)])  # stairs
    # outer west wall with an exit vestibule (twin: the outer east wall); from y = 0
    half += wall_run((0, 0), (0, oy), (1, 0), [Feature("gap", 5.5, 1.6), rec(11.0)])
    half += polyline_walls([(0.0, 5.5), (-2.0, 5.5), (-2.0, 7.1), (0.0, 7.1)])
    # inner block, south face with a side passage (twin: its north face); from x = 3
    half += wall_run(
        (ix0, iy0),
        (ix1, iy0),
        (0, -1),
        [rec(5.5), rec(12.0), Feature("gap", 16.0, 1.8), pil(21.0), rec(27.0)],
    )
    half += polyline_walls([(19.0, iy0), (19.0, 5.0), (20.8, 5.0), (20.8, iy0)])
    # inner block, west face (twin: its east face); from y = 3
    half += wall_run((ix0, iy0), (ix0, iy1), (-1, 0), [rec(4.5)])
    walls = _arr(half)
    walls = np.vstack([walls, half_turn(walls, centre)])

    clutter_half = _arr(
        [
            (14.0, 0.45, 15.2, 0.45),  # filing cabinet against the south wall
            (0.5, 2.5, 0.5, 3.7),  # whiteboard on wheels
            (29.5, -0.2, 29.5, 0.7),  # door standing open into the corridor
        ]
    )
    clutter = np.vstack([clutter_half, half_turn(clutter_half, centre)])
    labels = ("filing cabinet", "whiteboard", "open door") * 2

    h = w / 2.0
    route = np.array([[h, h], [ox - h, h], [ox - h, oy - h], [h, oy - h]])
    # corners at arc 0, 37, 50, 87 = phases 0 and 2.625 (mod 3.125): checkpoints at phase
    # 1.3125 stay >= 1.31 m from every corner; the half turn shifts arc positions by 50 m =
    # 16 spacings, so the checkpoints are symmetric too; the first one is on the south side
    lap = 2.0 * (ox - w + oy - w)
    s0 = 1.3125 + 3 * SYM_CHECKPOINT_SPACING_M
    cps = np.mod(s0 + SYM_CHECKPOINT_SPACING_M * np.arange(SYM_CHECKPOINT_COUNT), lap)

    dirs = _dirs(301, 4)
    mag_half = (
        dipole("steel pillar", 8.75, 0.15, 1.2, 12.0, 1.4, dirs[0]),
        dipole("steel pillar", 24.25, 2.85, 1.2, 10.0, 1.4, dirs[1]),
        dipole("stair steel", 24.0, -1.0, 0.8, 8.0, 2.5, dirs[2]),
        dipole("electrical cabinet", 3.0, 9.0, 1.0, 9.0, 1.4, dirs[3]),
    )
    mag = mag_half + tuple(
        MagSource(
            m.label,
            (ox - m.position[0], oy - m.position[1], m.position[2]),
            (-m.moment_am2[0], -m.moment_am2[1], m.moment_am2[2]),
        )
        for m in mag_half
    )
    return Building(
        name="corridor_symmetric",
        description="closed-loop corridor 40 m x 16 m, 3.0 m wide, symmetric under a half "
        "turn about its centre, no markers, 32 checkpoints 3.125 m apart",
        walls=walls,
        markers=(),
        route=route,
        route_closed=True,
        checkpoint_s=cps,
        clutter=clutter,
        clutter_labels=labels,
        mag_sources=mag,
        mag_texture=_texture(302),
        texture_seed=303,
    )


BUILDINGS: dict[str, Callable[[], Building]] = {
    "corridor_loop": corridor_loop,
    "office": office,
    "corridor_symmetric": corridor_symmetric,
}
"""Building name -> factory."""
