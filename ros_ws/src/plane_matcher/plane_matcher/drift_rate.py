"""The VIO drift rate measured from the plane matcher's own accepted transforms (ROS-free).

The published covariance of a fix (`matcher._published_cov_sc`) counts the error that all
old planes share: VIO drift has moved the odom frame under a plane by about
`rate x metres walked since it was registered`. How fast a phone's VIO drifts varies from
one device, session and building to the next (the shared samples drift about a third of
the simulator's 2 cm/m, some simulated seeds twice as much), so a configured rate makes the
covariance too large on some recordings and too small on others.

The rate is observable, though: the accepted transform `map <- odom` is the plane matcher's
measurement of where VIO's frame lies, so its change between two accepted transforms is
the drift VIO accumulated in between. For each accepted transform k, with the latest
earlier one j that lies at least `pair_m` (and at most 2 `pair_m`) of walking before it,

    delta = c_k - (R(yaw_j) (a_k - a_j) + c_j)   (transform j carried to the device at k)
    sample = |delta|^2 / (2 ds^2),  ds = path_k - path_j

(per axis, m^2/m^2), and the squared rate is their running average over about `average_m`
of walking, rate^2 += (sample - rate^2) min(1, walked since the last sample / average_m),
starting from the configured `plane_drift_per_m`. A sample beyond `MAX_RATE_PER_M` is a
relock onto another transform, not drift, and is left out; the pairs restart when the
tracker is lost. The fixes' own errors enter delta too, so the rate errs on the high side
where fixes are poor. Only the published covariance uses it: the matching, the plane
weights and the tracker's decisions are unchanged."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .segments import FloatArray

#: a transform change faster than this (m per metre walked) is a relock, not VIO drift
MAX_RATE_PER_M = 0.2


class DriftRateEstimator:
    """Running estimate of VIO's drift rate (m/m) from the accepted transforms."""

    def __init__(self, prior_rate_per_m: float, pair_m: float, average_m: float) -> None:
        self.prior = max(float(prior_rate_per_m), 0.0)
        self.pair_m = float(pair_m)
        self.average_m = max(float(average_m), 1e-6)
        self._rate2 = self.prior**2
        self._hist: deque[tuple[float, float, float, float, float, float]] = deque()
        self._last_path: float | None = None
        self.samples = 0
        self.rejected = 0

    @property
    def rate_per_m(self) -> float:
        return math.sqrt(self._rate2)

    @property
    def scale(self) -> float:
        """The measured rate over the configured one (1 while nothing was measured)."""
        if self.prior <= 0.0:
            return 1.0
        return self.rate_per_m / self.prior

    def reset_pairs(self) -> None:
        """Forget the earlier transforms (the tracker lost its lock); keep the rate."""
        self._hist.clear()
        self._last_path = None

    def add(self, path_m: float, anchor: FloatArray, x: FloatArray) -> None:
        """One accepted transform: anchored parameters x = (c_x, c_y, yaw, ...) about the
        device position `anchor` (odom) at `path_m` metres walked."""
        ax, ay = float(anchor[0]), float(anchor[1])
        cx, cy, yaw = float(x[0]), float(x[1]), float(x[2])
        if not all(math.isfinite(v) for v in (path_m, ax, ay, cx, cy, yaw)):
            return
        hist = self._hist
        while len(hist) > 1 and path_m - hist[1][0] >= self.pair_m:
            hist.popleft()  # hist[0] stays the latest at least pair_m back
        if hist and self.pair_m <= path_m - hist[0][0] <= 2.0 * self.pair_m:
            pj, axj, ayj, cxj, cyj, yawj = hist[0]
            ds = path_m - pj
            c, s = math.cos(yawj), math.sin(yawj)
            dx, dy = ax - axj, ay - ayj
            ex = cx - (c * dx - s * dy + cxj)
            ey = cy - (s * dx + c * dy + cyj)
            sample = (ex * ex + ey * ey) / (2.0 * ds * ds)
            if sample <= MAX_RATE_PER_M**2:
                since = ds if self._last_path is None else path_m - self._last_path
                self._rate2 += (sample - self._rate2) * min(1.0, max(since, 0.0) / self.average_m)
                self._last_path = path_m
                self.samples += 1
            else:
                self.rejected += 1
        hist.append((float(path_m), ax, ay, cx, cy, yaw))


def _psd_sqrt(c: FloatArray) -> FloatArray:
    """The symmetric square root of a symmetric positive semi-definite matrix."""
    lam, vec = np.linalg.eigh(0.5 * (c + c.T))
    return np.asarray((vec * np.sqrt(np.maximum(lam, 0.0))) @ vec.T, dtype=np.float64)


class StaleDirections:
    """The position error along directions that only old planes constrain (ROS-free).

    VIO drift is correlated: over D metres walked the odom frame slides by about
    rate x D, not rate x sqrt(D). A fix whose position along some direction (along a
    corridor) is held only by planes registered long ago, or by the prior, carries the
    drift accumulated since that direction was last constrained by fresh planes, while the
    match's own covariance (the old planes' shared drift from their ages, the prior's
    random walk) can claim less. The state is a 2x2 square root L of that error's
    covariance in the map frame; between two accepted fixes it grows linearly in the
    distance walked and shrinks where the fresh planes' information F (their rows in the
    match, `Candidate.fresh_position_information`) constrains it:

        L' = L + r x dd x I,  C = L' L'                        (sigma grows linearly)
        C+ = C - C H (I + H C H)^-1 H C,  F = H H               (= (C^-1 + F)^-1)
        L  = sqrt(C+)

    The published position covariance P is raised to at least C+ along C+'s eigenvectors
    (`floor`): where the match already claims more (the old planes' drift term), nothing is
    added, so the two are not counted twice. `reset` when the lock is lost.

    r = sqrt(2) x the per-axis rate (`DriftRateEstimator.rate_per_m`): the drift along one
    direction can be all of the 2-D drift |delta| / ds (a VIO scale error drifts along the
    track only, which is the direction a corridor leaves unconstrained)."""

    def __init__(self) -> None:
        self._root = np.zeros((2, 2))
        self._path: float | None = None

    def reset(self) -> None:
        self._root = np.zeros((2, 2))
        self._path = None

    def update(self, path_m: float, rate_per_m: float, fresh_info: FloatArray) -> FloatArray:
        """One accepted fix at `path_m` metres walked (`rate_per_m`: the per-axis drift
        rate); returns C+ (2, 2), m^2."""
        dd = 0.0 if self._path is None else max(0.0, float(path_m) - self._path)
        self._path = float(path_m)
        r = math.sqrt(2.0) * max(float(rate_per_m), 0.0)
        root = self._root + r * dd * np.eye(2)
        c = root @ root
        f = np.asarray(fresh_info, dtype=np.float64)
        if not np.isfinite(f).all():
            f = np.zeros((2, 2))
        h = _psd_sqrt(f)
        hc = h @ c
        c_post = c - hc.T @ np.linalg.solve(np.eye(2) + hc @ h, hc)
        c_post = 0.5 * (c_post + c_post.T)
        self._root = _psd_sqrt(c_post)
        return c_post

    @staticmethod
    def floor(pos_cov: FloatArray, c: FloatArray) -> FloatArray:
        """`pos_cov` (2, 2) raised to at least `c` along each eigenvector u of c:
        P + sum_u max(0, c_u - u' P u) u u'."""
        lam, vec = np.linalg.eigh(0.5 * (c + c.T))
        out = np.array(pos_cov, dtype=np.float64)
        for k in range(2):
            u = vec[:, k]
            extra = float(lam[k]) - float(u @ out @ u)
            if extra > 0.0:
                out = out + extra * np.outer(u, u)
        return out
