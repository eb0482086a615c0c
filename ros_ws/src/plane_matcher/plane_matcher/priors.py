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
from scipy.stats import chi2

from indoorloc_core.geometry import wrap_angle

from .matcher import Candidate, MatchConfig, distinct
from .segments import BoolArray, FloatArray, anchored_offset


@dataclass(frozen=True)
class HeadingTerm:
    """The transform's yaw an outside heading implies: yaw(T) ~ N(yaw_rad, var)."""

    yaw_rad: float
    var: float
    key: object = None
    """Which outside statement this is (source, stamp): the same message handed to several
    updates counts once in the lock watch (`LockWatch`); None: a new statement each time."""


@dataclass(frozen=True)
class PointTerm:
    """An outside position: the device, at `odom_xy` in odom, stood at `map_xy` in the map,
    T(odom_xy) ~ N(map_xy, cov)."""

    odom_xy: FloatArray  # (2,)
    map_xy: FloatArray  # (2,)
    cov: FloatArray  # (2, 2)
    key: object = None  # as HeadingTerm.key


Term = HeadingTerm | PointTerm


@dataclass(frozen=True)
class OutsidePrior:
    """The outside statements valid at one update, with the sources they came from."""

    terms: tuple[Term, ...]
    sources: tuple[str, ...] = ()


def term_d2(term: Term, c: Candidate, anchor: FloatArray) -> float:
    """Squared Mahalanobis distance of candidate `c` (anchored at `anchor`) from one term,
    its own uncertainty (`cov_batch`, the match's alone) included."""
    return term_d2_x(term, c.x, c.cov_batch, anchor)


def term_d2_x(term: Term, x: FloatArray, cov: FloatArray, anchor: FloatArray) -> float:
    """`term_d2` of the anchored parameters x (4,) with covariance cov (4, 4)."""
    if isinstance(term, HeadingTerm):
        r = float(wrap_angle(float(x[2]) - term.yaw_rad))
        s = term.var + max(float(cov[2, 2]), 0.0)
        return r * r / s if s > 0 else math.inf
    # T(p) = e^ls R(yaw) (p - a) + c:  dT/dc = I,  dT/dyaw = J v,  v = e^ls R(yaw) (p - a)
    v = anchored_offset(x, anchor, term.odom_xy)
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
        r2 = xs[:, 0:2] + anchored_offset(xs, a, t.odom_xy) - t.map_xy
        info = np.linalg.inv(t.cov)
        ok &= np.einsum("hi,ij,hj->h", r2, info, r2) <= gate_chi2
    return ok


# --------------------------------------------------------------------------- lock watch
def chi2_gate(dof: int, p: float) -> float:
    """The chi-square value exceeded with probability `p` at `dof` degrees of freedom."""
    return float(chi2.ppf(1.0 - p, max(int(dof), 1)))


def term_kind(t: Term) -> str:
    return "heading" if isinstance(t, HeadingTerm) else "point"


@dataclass(frozen=True)
class _Stated:
    """An outside statement that contradicted the lock, with when it was made."""

    term: Term
    path_m: float
    t_s: float


class LockWatch:
    """While tracking: do the outside sources keep contradicting the lock?

    Every *new* outside statement (a term whose `key` was not seen before) is compared
    with the tracked transform under their joint covariance (`term_d2_x`: the term's own
    covariance, grown by VIO drift since it was made, plus the state's); it contradicts
    the lock when d^2 exceeds the chi-square value of probability `p` at the term's
    dimension (1 for a heading, 2 for a position). A statement of one kind (heading or
    position) that agrees with the lock clears the contradictions of that kind: the
    sources must *keep* contradicting it. The lock is contradicted (`verdict`) when

    * at least `min_statements` distinct contradicting statements are held,
    * spanning at least `min_path_m` of walking (VIO-carried: not one view repeated),
    * mutually consistent, and consistent with the statements of the other kind that
      agreed with the lock meanwhile: one rigid transform explains them all (least
      squares over their residuals, every one carried to now through VIO with the drift
      model's growth; its chi-square passes the same probability at its degrees of
      freedom). Sources that contradict each other (a heading pointing at one twin,
      positions at the other) end nothing: the lock agrees with one of them,
    * and that transform is `distinct` from the lock (the matcher's own separation: more
      than `ambiguity_separation_m` / `_deg` apart), so a source biased by less than the
      matcher's own resolution can never end a lock.

    With only headings the transform's position is not observed: the test is on yaw
    alone (the alternative keeps the lock's position)."""

    def __init__(self, min_statements: int, min_path_m: float, p: float) -> None:
        self.min_statements = min_statements
        self.min_path_m = min_path_m
        self.p = p
        self.held: list[_Stated] = []  # contradicting statements
        self.agreed: list[_Stated] = []  # agreeing ones made since the first held one
        self._seen: dict[object, None] = {}

    def reset(self) -> None:
        self.held = []
        self.agreed = []

    def new_terms(self, prior: OutsidePrior | None) -> list[Term]:
        """The terms of `prior` not seen before (each key once)."""
        if prior is None:
            return []
        out = []
        for t in prior.terms:
            if t.key is not None:
                if t.key in self._seen:
                    continue
                self._seen[t.key] = None
                if len(self._seen) > 256:
                    self._seen.pop(next(iter(self._seen)))
            out.append(t)
        return out

    def agrees(self, t: Term, x: FloatArray, cov: FloatArray, anchor: FloatArray) -> bool:
        dof = 1 if isinstance(t, HeadingTerm) else 2
        return term_d2_x(t, x, cov, anchor) <= chi2_gate(dof, self.p)

    def observe(self, terms: list[Term], x: FloatArray, cov: FloatArray, anchor: FloatArray,
                path_m: float, t_s: float) -> None:
        """Compare new statements with the tracked transform x, cov (anchored at
        `anchor`)."""
        for t in terms:
            if self.agrees(t, x, cov, anchor):
                k = term_kind(t)
                self.held = [h for h in self.held if term_kind(h.term) != k]
                self.agreed.append(_Stated(t, path_m, t_s))
            else:
                self.held.append(_Stated(t, path_m, t_s))
        if not self.held:
            self.agreed = []
            return
        first = min(h.path_m for h in self.held)
        self.agreed = [a for a in self.agreed if a.path_m >= first][-4 * self.min_statements:]

    def verdict(self, x: FloatArray, anchor: FloatArray, path_m: float, t_s: float,
                mcfg: MatchConfig, drift: tuple[float, float, float]) -> FloatArray | None:
        """The alternative transform (anchored parameters at `anchor`) the held statements
        agree on, when they contradict the lock as the class says; else None. `drift`:
        the tracker's (xy m/sqrt(m), yaw rad/sqrt(m), yaw rad/sqrt(s)) random walks."""
        if self.min_statements <= 0 or len(self.held) < self.min_statements:
            return None
        paths = [h.path_m for h in self.held]
        if max(paths) - min(paths) < self.min_path_m:
            return None
        alt = fit_rigid(self.held + self.agreed, x, anchor, path_m, t_s, drift)
        if alt is None:
            return None
        xa, chi, dof = alt
        if dof > 0 and chi > chi2_gate(dof, self.p):
            return None  # the contradicting statements disagree among themselves
        return xa if distinct(xa, x, mcfg) else None


def _carried_cov(h: _Stated, path_m: float, t_s: float, drift: tuple[float, float, float]
                 ) -> tuple[float, FloatArray]:
    dd = max(0.0, path_m - h.path_m)
    dt = max(0.0, t_s - h.t_s)
    q_xy, q_yaw, q_yaw_t = drift
    return q_yaw**2 * dd + q_yaw_t**2 * dt, np.eye(2) * q_xy**2 * dd


def fit_rigid(held: list[_Stated], x_lock: FloatArray, anchor: FloatArray, path_m: float,
              t_s: float, drift: tuple[float, float, float]
              ) -> tuple[FloatArray, float, int] | None:
    """The rigid transform (c, yaw at `anchor`, the lock's scale) that best explains the
    statements `held` (weighted least squares, Gauss-Newton from each of the starting yaws
    the statements suggest: the headings' mean, the yaw between the two farthest
    positions, the lock's), its chi-square and degrees of freedom; positions not observed
    (headings only) keep the lock's. None when the statements give nothing to fit."""
    a = np.asarray(anchor, dtype=np.float64)
    heads: list[tuple[HeadingTerm, float]] = []
    pts: list[tuple[PointTerm, FloatArray]] = []
    for h in held:
        q_yaw, q_xy = _carried_cov(h, path_m, t_s, drift)
        if isinstance(h.term, HeadingTerm):
            heads.append((h.term, q_yaw))
        else:
            pts.append((h.term, q_xy))
    if not heads and not pts:
        return None
    sc = math.exp(float(x_lock[3]))
    starts = [float(x_lock[2])]
    if heads:
        w = np.array([1.0 / (t.var + q) for t, q in heads])
        ang = np.array([t.yaw_rad for t, _ in heads])
        starts.append(math.atan2(float(w @ np.sin(ang)), float(w @ np.cos(ang))))
    if len(pts) >= 2:
        best = (0.0, 0, 0)
        for i in range(len(pts)):
            for j in range(i + 1, len(pts)):
                dd = float(np.hypot(*(pts[j][0].odom_xy - pts[i][0].odom_xy)))
                best = max(best, (dd, i, j))
        if best[0] > 1.0:
            ti, tj = pts[best[1]][0], pts[best[2]][0]
            do, dm = tj.odom_xy - ti.odom_xy, tj.map_xy - ti.map_xy
            starts.append(math.atan2(dm[1], dm[0]) - math.atan2(do[1], do[0]))
    fits = [_gauss_newton(heads, pts, x_lock, yaw0, a, sc) for yaw0 in starts]
    ok = [f for f in fits if f is not None]
    return min(ok, key=lambda f: f[1]) if ok else None


def _gauss_newton(heads: list[tuple[HeadingTerm, float]],
                  pts: list[tuple[PointTerm, FloatArray]], x_lock: FloatArray, yaw0: float,
                  a: FloatArray, sc: float) -> tuple[FloatArray, float, int] | None:
    x = np.asarray(x_lock, dtype=np.float64).copy()
    x[2] = yaw0
    if pts:
        r0 = [t.map_xy - sc * _rot(float(x[2])) @ (t.odom_xy - a) for t, _ in pts]
        x[0:2] = np.mean(r0, axis=0)
    free = [0, 1, 2] if pts else [2]
    n_res = len(heads) + 2 * len(pts)
    chi, rank = math.inf, 0
    for _ in range(10):
        rows, res = [], []
        for t, q in heads:
            s = math.sqrt(t.var + q)
            res.append(float(wrap_angle(float(x[2]) - t.yaw_rad)) / s)
            rows.append(np.array([0.0, 0.0, 1.0]) / s)
        for tp, qc in pts:
            v = sc * _rot(float(x[2])) @ (np.asarray(tp.odom_xy) - a)
            r = x[0:2] + v - tp.map_xy
            try:
                li = np.linalg.inv(np.linalg.cholesky(tp.cov + qc))
            except np.linalg.LinAlgError:
                return None
            res.extend(li @ r)
            rows.extend(li @ np.array([[1.0, 0.0, -v[1]], [0.0, 1.0, v[0]]]))
        rv = np.asarray(res)
        chi = float(rv @ rv)
        step, _, rank, _ = np.linalg.lstsq(np.asarray(rows)[:, free], -rv, rcond=None)
        x[free] += step
        if float(np.abs(step).max()) < 1e-6:
            break
    if not math.isfinite(chi):
        return None
    x[2] = float(wrap_angle(float(x[2])))
    return x, chi, n_res - int(rank)


def _rot(yaw: float) -> FloatArray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])
