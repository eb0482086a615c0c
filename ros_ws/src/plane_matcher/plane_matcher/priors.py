"""Outside priors on the `map <- odom` transform, used only to choose among the matcher's
own candidates (ROS-free).

Two sources, neither of which depends on plane fixes (docs/plane_matcher.md, "Outside
priors"):

* a rough **device heading** in the map, from `/pdr/odom` (pdr_fusion's dead reckoning:
  gyro + magnetometer heading in `pdr_odom`, x magnetic east) plus a yaw offset;
* a **device pose** in the map, from `/marker_locator/fix` (a tag sighting: position and,
  usually, yaw).

Each is taken at its own stamp t and carried into a statement about the transform through
the VIO pose at t (device position a_t and yaw psi_t in odom):

    heading term: yaw(T) = h_map - psi_t,            var = sigma_h^2 + Q_yaw(t -> now)
    point term:   T(a_t) = p_map,                    cov = Sigma_p + Q_xy(t -> now)

(Q: the tracker's drift model over the distance walked and the time since t, as
`tracker.propagate` grows its own prior). A candidate x (anchored at a) gets

    d^2 = sum over terms of r' (S_term + J C J')^-1 r,    r = the term's residual,

with C the candidate's own covariance and J the residual's Jacobian in (c, yaw). The
prior *chooses* (`choose`): among the candidates of the matcher's top group the one with
the smallest d^2, if it is consistent with the prior (d^2 <= gate), rules out every
distinct candidate whose likelihood is at least `decisive_ratio` times smaller,
exp(-(d_j^2 - d_k^2) / 2) <= 1 / ratio. Nothing is moved: the candidates kept are the
matcher's own, refined from the planes alone. A global search also spends extra
refinements on the hypotheses the prior finds plausible (`plausible`), in addition to its
usual ones, so that twins it will rule out do not crowd them out."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from indoorloc_core.geometry import wrap_angle

from .matcher import Candidate, MatchConfig, distinct
from .segments import BoolArray, FloatArray


@dataclass(frozen=True)
class HeadingTerm:
    """The transform's yaw an outside heading implies: yaw(T) ~ N(yaw_rad, var)."""

    yaw_rad: float
    var: float


@dataclass(frozen=True)
class PointTerm:
    """An outside position: the device, at `odom_xy` in odom, stood at `map_xy` in the map,
    T(odom_xy) ~ N(map_xy, cov)."""

    odom_xy: FloatArray  # (2,)
    map_xy: FloatArray  # (2,)
    cov: FloatArray  # (2, 2)


Term = HeadingTerm | PointTerm


@dataclass(frozen=True)
class OutsidePrior:
    """The outside statements valid at one update, with the sources they came from."""

    terms: tuple[Term, ...]
    sources: tuple[str, ...] = ()


def term_d2(term: Term, c: Candidate, anchor: FloatArray) -> float:
    """Squared Mahalanobis distance of candidate `c` (anchored at `anchor`) from one term,
    its own uncertainty (`cov_batch`, the match's alone) included."""
    cov = c.cov_batch
    if isinstance(term, HeadingTerm):
        r = float(wrap_angle(float(c.x[2]) - term.yaw_rad))
        s = term.var + max(float(cov[2, 2]), 0.0)
        return r * r / s if s > 0 else math.inf
    # T(p) = e^ls R(yaw) (p - a) + c:  dT/dc = I,  dT/dyaw = J v,  v = e^ls R(yaw) (p - a)
    x = c.x
    sc = math.exp(float(x[3]))
    cy, sy = math.cos(float(x[2])), math.sin(float(x[2]))
    d = np.asarray(term.odom_xy, dtype=np.float64) - np.asarray(anchor, dtype=np.float64)
    v = sc * np.array([cy * d[0] - sy * d[1], sy * d[0] + cy * d[1]])
    r2 = x[0:2] + v - term.map_xy
    jac = np.array([[1.0, 0.0, -v[1]], [0.0, 1.0, v[0]]])
    s2 = term.cov + jac @ cov[:3, :3] @ jac.T
    try:
        return float(r2 @ np.linalg.solve(s2, r2))
    except np.linalg.LinAlgError:
        return math.inf


def prior_d2(prior: OutsidePrior, c: Candidate, anchor: FloatArray) -> float:
    """The candidate's squared Mahalanobis distance from all terms (independent sources)."""
    return float(sum(term_d2(t, c, anchor) for t in prior.terms))


@dataclass(frozen=True)
class Choice:
    """What the prior concluded: the candidate it favours (None: no opinion) and the
    candidates it rules out."""

    favoured: Candidate | None
    ruled_out: tuple[Candidate, ...]


def choose(cands: list[Candidate], group: list[Candidate], prior: OutsidePrior | None,
           anchor: FloatArray, decisive_ratio: float, gate_chi2: float,
           mcfg: MatchConfig) -> Choice:
    """The candidates (of `cands`) the outside prior rules out in favour of the member of
    `group` (the matcher's top candidates) it fits best, if that one is consistent with it
    (d^2 <= `gate_chi2`); a candidate is ruled out when it is distinct from the favoured
    one and its likelihood is at least `decisive_ratio` times smaller. Without terms, a
    prior inconsistent with every top candidate, or no decisive difference: nothing."""
    if prior is None or not prior.terms or not group:
        return Choice(None, ())
    d2 = {id(c): prior_d2(prior, c, anchor) for c in cands}
    for c in group:
        d2.setdefault(id(c), prior_d2(prior, c, anchor))
    fav = min(group, key=lambda c: d2[id(c)])
    dk = d2[id(fav)]
    if not math.isfinite(dk) or dk > gate_chi2:
        return Choice(None, ())
    log_ratio = math.log(decisive_ratio)
    out = tuple(c for c in cands if c is not fav and distinct(c.x, fav.x, mcfg)
                and 0.5 * (d2[id(c)] - dk) >= log_ratio)
    return Choice(fav, out)


def plausible(prior: OutsidePrior, xs: FloatArray, anchor: FloatArray,
              gate_chi2: float) -> BoolArray:
    """Which hypotheses xs (H, 4) (anchored at `anchor`, not refined: no covariance of
    their own) pass `gate_chi2` against each term of `prior`."""
    xs = np.asarray(xs, dtype=np.float64).reshape(-1, 4)
    ok = np.ones(xs.shape[0], dtype=bool)
    a = np.asarray(anchor, dtype=np.float64)
    for t in prior.terms:
        if isinstance(t, HeadingTerm):
            r = np.asarray(wrap_angle(xs[:, 2] - t.yaw_rad))
            ok &= r * r <= gate_chi2 * t.var
            continue
        sc = np.exp(xs[:, 3])
        cy, sy = np.cos(xs[:, 2]), np.sin(xs[:, 2])
        d = np.asarray(t.odom_xy, dtype=np.float64) - a
        px = xs[:, 0] + sc * (cy * d[0] - sy * d[1]) - t.map_xy[0]
        py = xs[:, 1] + sc * (sy * d[0] + cy * d[1]) - t.map_xy[1]
        r2 = np.stack([px, py], axis=1)
        info = np.linalg.inv(t.cov)
        ok &= np.einsum("hi,ij,hj->h", r2, info, r2) <= gate_chi2
    return ok
