"""Temporal logic of the plane matcher: prior propagation, consistency, relocalization
(ROS-free).

State: the last accepted map <- odom transform as anchored parameters x = (cx, cy, yaw,
ln s) about the device position a in odom at that time, with covariance P. Between
updates the transform is a random walk driven by the distance walked (VIO drift grows with
distance) and by time (heading drift of a standing device):

    c' = c + s R(yaw) (a' - a)        (the anchor moves to the new device position a')
    F  = [[I, s J R (a' - a), s R (a' - a)], [0, 1, 0], [0, 0, 1]],  J = [[0, -1], [1, 0]]
    P' = F P F^T + Q,  Q = diag(q_xy^2 dd, q_xy^2 dd, q_yaw^2 dd + q_yaw_t^2 dt, q_s^2 dd)

States:

* LOST (no prior): every update searches the whole map; the tracker locks onto a candidate
  that has stayed among the best, consistent with itself under VIO, for `confirm_updates`
  updates, with no rival close to it now or over those updates (`_update_lost`).
* TRACKING: a local search within the propagated prior's window. A candidate is accepted
  if its Mahalanobis distance from the prior passes `gate_chi2` and no other
  prior-consistent candidate rivals it; a clearly better inconsistent candidate must win
  `switch_updates` updates in a row to replace the state; after `lost_after_updates`
  updates in a row without an acceptable match, or once the prior's position sigma
  exceeds `max_prior_sigma_m`, the tracker is LOST again. While the prior is tight
  (`fast_sigma_m`) most updates take the fast path (the prior refined directly, no
  hypotheses); every `verify_every`-th update, and any update whose fast result loses
  support, runs the full local search with its ambiguity test.

Outside priors (`priors.OutsidePrior`: a rough heading from `/pdr/odom`, a pose from
`/marker_locator/fix`, both independent of the plane fixes) only choose: when LOST, the
candidates a decisive prior rules out (`priors.choose`) are removed before the ambiguity
and confirmation tests, so a twin the planes cannot tell apart no longer blocks the lock.
While TRACKING, the same outside statements are watched (`priors.LockWatch`): when they
keep contradicting the lock (several distinct statements over some distance walked, each
beyond a chi-square gate, all explained by one rigid transform distinct from the lock),
the lock is dropped back to LOST and vetoed until a source agrees with it again, so that
the priors and the lock tests choose again among the matcher's own candidates.
No candidate is moved by a prior, and without one the decisions are unchanged."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from .drift_rate import StaleDirections
from .matcher import (
    FRESH_WEIGHT,
    Candidate,
    Detections,
    LockEvidence,
    MatchConfig,
    MatchResult,
    Prior,
    distinct,
    mahalanobis2,
    match,
    rival,
)
from .model import WallModel
from .priors import (
    HeadingTerm,
    LockWatch,
    OutsidePrior,
    PointTerm,
    Term,
    choose,
    plausible,
    prior_d2,
    term_kind,
)
from .segments import BoolArray, FloatArray, Sim2, anchored_offset

LOST = "lost"
TRACKING = "tracking"


@dataclass(frozen=True)
class TrackerConfig:
    """Temporal-logic parameters (built from the component's ParamSpecs)."""

    min_inliers: int = 4
    min_support: float = 2.0
    """Support (sum of the inliers' reliability weights) a match needs to lock (LOST) ..."""
    track_min_support: float = 0.5
    """... and to be accepted while TRACKING: the planes of a long straight age with the
    distance walked (their lines are registered once), so the support of a good lock decays
    there although its inliers agree with the prior; the inlier count, the fresh-fraction
    test and the prior's gate still apply."""
    min_fresh_fraction: float = 0.5
    """At least this fraction of the fresh planes (reliability >= 0.5) must be inliers."""
    ambiguity_ratio: float = 0.8
    confirm_updates: int = 3
    switch_updates: int = 4
    lost_after_updates: int = 6
    gate_chi2: float = 16.3
    max_prior_sigma_m: float = 3.0
    xy_rw_m_per_sqrt_m: float = 0.05
    yaw_rw_rad_per_sqrt_m: float = math.radians(0.3)
    yaw_rw_rad_per_sqrt_s: float = math.radians(0.02)
    scale_rw_per_sqrt_m: float = 0.002
    fast_sigma_m: float = 0.3
    """Tracking fast path: with a prior tighter than this, refine the prior directly..."""
    verify_every: int = 4
    """... except every `verify_every`-th update, which runs the full local search (with
    its ambiguity test); 1 disables the fast path."""
    fast_min_ratio: float = 0.7
    """A fast result whose support falls below this fraction of the last full match's is
    not trusted: the full local search runs in the same update."""
    prior_decisive_ratio: float = 100.0
    """When lost, an outside prior rules out a candidate whose likelihood under it is at
    least this many times smaller than that of the top candidate it fits best ..."""
    prior_tie_ratio: float = 0.9
    """... the top candidates being those the planes rate (nearly) as good as the best:
    quality at least this fraction of the best's (twins of a symmetric building tie)."""
    confirm_new_planes: int = 3
    """When lost, a lock also needs this many planes that came into view after its
    hypothesis was first seen to be its inliers (`LockEvidence`: predicted, not only
    fitted; 0 = off), two of them (when 2 or more are asked for) crossing at least at
    `min_pair_angle` (parallel new planes do not confirm the position along them)."""
    lock_drop_statements: int = 3
    """When tracking: this many distinct outside statements that contradict the lock, ...
    (`priors.LockWatch`; 0 = off)"""
    lock_drop_path_m: float = 3.0
    """... made over at least this distance walked, ..."""
    lock_drop_p: float = 0.001
    """... each outside the chi-square gate of this probability (and mutually consistent at
    it, on a transform distinct from the lock) drop the lock back to LOST."""
    stale_drift_cov: bool = True
    """Along directions no fresh plane has constrained for D metres walked, the published
    position covariance is at least (sqrt(2) rate x D)^2 (`drift_rate.StaleDirections`;
    rate: the per-axis drift rate measured from the accepted transforms, or ...)"""
    stale_drift_per_m: float = 0.02
    """... this one (the configured plane drift rate) when none is given."""
    lost_memory: bool = True
    """When a lock is lost because its matches stopped fitting (not ended by the outside
    sources), its last accepted estimate, carried by VIO with the drift model's growth, is
    a prior of the tracker's own while lost: it chooses among the candidates as an outside
    prior does (`priors.choose`), until its position sigma exceeds `max_prior_sigma_m`."""


@dataclass
class _Estimate:
    x: FloatArray
    cov: FloatArray
    anchor: FloatArray
    path_m: float
    t_s: float
    count: int = 1


@dataclass(frozen=True)
class Decision:
    """What one update concluded."""

    status: str  # accepted | confirming | ambiguous | contested | rejected | no_match | few
    mode: str  # global | local | none
    state: str  # the tracker state after the update
    transform: Sim2 | None = None  # the accepted map <- odom transform
    x: FloatArray | None = None  # accepted anchored parameters at `anchor`
    cov: FloatArray | None = None  # their covariance (4, 4), as published (Candidate.cov_fix,
    # floored along the directions only old planes constrain, `StaleDirections`)
    anchor: FloatArray | None = None
    inliers: int = 0
    n_planes: int = 0
    n_hypotheses: int = 0
    match_s: float = 0.0  # wall time of the match itself
    match_cpu_s: float = 0.0  # its CPU time (this thread)
    prior_ruled_out: int = 0  # candidates an outside prior ruled out in this update
    lock_dropped: bool = False  # the outside sources ended the lock in this update

    @property
    def accepted(self) -> bool:
        return self.status == "accepted"


def propagate(est: _Estimate, anchor: FloatArray, path_m: float, t_s: float,
              cfg: TrackerConfig) -> Prior:
    """The estimate moved to a new anchor, its covariance grown by the drift model."""
    x = est.x
    v = anchored_offset(x, est.anchor, anchor)  # s R (a' - a)
    xn = x.copy()
    xn[0:2] = x[0:2] + v
    f = np.eye(4)
    f[0:2, 2] = (-v[1], v[0])  # d c' / d yaw = s J R (a' - a)
    f[0:2, 3] = v  # d c' / d ln s = s R (a' - a)
    dd = max(0.0, float(path_m) - est.path_m)
    dt = max(0.0, float(t_s) - est.t_s)
    q = np.diag([
        cfg.xy_rw_m_per_sqrt_m**2 * dd,
        cfg.xy_rw_m_per_sqrt_m**2 * dd,
        cfg.yaw_rw_rad_per_sqrt_m**2 * dd + cfg.yaw_rw_rad_per_sqrt_s**2 * dt,
        cfg.scale_rw_per_sqrt_m**2 * dd,
    ])
    return Prior(xn, f @ est.cov @ f.T + q)


def _sigma_xy(cov: FloatArray) -> float:
    return float(math.sqrt(max(float(np.linalg.eigvalsh(cov[:2, :2]).max()), 0.0)))


class Tracker:
    """Runs matches over time and decides which transforms to accept."""

    def __init__(self, match_cfg: MatchConfig, cfg: TrackerConfig,
                 rng: np.random.Generator | None = None) -> None:
        self.mcfg = match_cfg
        self.cfg = cfg
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.state = LOST
        self.est: _Estimate | None = None
        # LOST: top-group candidates of the last update with their recent qualities
        self.tracks: list[tuple[Candidate, list[float], _Estimate]] = []
        self.recent: list[_Estimate] = []  # LOST: the last search's candidates
        self.challenger: _Estimate | None = None  # TRACKING: a rival of the state
        self.fails = 0
        self.since_full = 0  # tracking updates since the last full local search
        self.full_support = 0.0  # support of the last full local search's accepted match
        self.last_result: MatchResult | None = None
        self._ruled_out = 0  # candidates the outside prior ruled out in this update
        self.evidence = LockEvidence()  # LOST: new planes each top candidate has explained
        # TRACKING: outside statements that contradict the lock; after a drop, the dropped
        # hypothesis (and the kinds of statement that contradicted it) is vetoed while lost
        self.watch = LockWatch(cfg.lock_drop_statements, cfg.lock_drop_path_m,
                               cfg.lock_drop_p)
        self.veto: tuple[_Estimate, set[str]] | None = None
        self.drops = 0  # locks the outside sources ended
        # LOST after the matches stopped fitting: the lock's last accepted estimate with its
        # published covariance
        self.memory: _Estimate | None = None
        self.est_published = np.eye(4)  # TRACKING: the published covariance of `est`
        # TRACKING: the drift along directions only old planes constrain (drift_rate.py)
        self.stale = StaleDirections()
        self.drift_rate_per_m = cfg.stale_drift_per_m

    def reset(self) -> None:
        """Forget everything (e.g. the map changed)."""
        self.state = LOST
        self.est = self.challenger = None
        self.tracks = []
        self.recent = []
        self.fails = 0
        self.full_support = 0.0
        self.evidence.reset()
        self.watch.reset()
        self.veto = None
        self.memory = None
        self.stale.reset()

    @property
    def memory_tight(self) -> bool:
        """The lost lock was tight when last accepted: its published position sigma within
        half the matcher's resolution (`distinct_xy_m` / 2)."""
        return (self.memory is not None
                and _sigma_xy(self.memory.cov) <= 0.5 * self.mcfg.distinct_xy_m)

    def forget_memory(self) -> None:
        """Drop the lost lock's memory (`lost_memory`): VIO reset or jumped, so the odom
        positions it was carried by are in another frame."""
        self.memory = None

    def prior(self, anchor: FloatArray, path_m: float, t_s: float) -> Prior | None:
        """The propagated state at `anchor`, or None when LOST."""
        if self.est is None:
            return None
        return propagate(self.est, anchor, path_m, t_s, self.cfg)

    def update(self, dets: Detections, model: WallModel, anchor: FloatArray, path_m: float,
               t_s: float, outside: OutsidePrior | None = None,
               drift_rate_per_m: float | None = None) -> Decision:
        """One matching update with detections `dets` (odom) at device position `anchor`;
        `outside`: what sources independent of the plane fixes say about the transform now
        (used only to choose among the candidates when lost); `drift_rate_per_m`: VIO's
        drift rate as measured (`DriftRateEstimator`), else `stale_drift_per_m`."""
        if drift_rate_per_m is not None and math.isfinite(drift_rate_per_m):
            self.drift_rate_per_m = float(drift_rate_per_m)
        anchor = np.asarray(anchor, dtype=np.float64).reshape(2)
        prior = self.prior(anchor, path_m, t_s)
        if prior is not None and _sigma_xy(prior.cov) > self.cfg.max_prior_sigma_m:
            self._lose()
            prior = None
        dropped = False
        new_terms = self.watch.new_terms(outside)
        if prior is not None and new_terms:
            dropped = self._watch_lock(new_terms, prior, anchor, path_m, t_s)
            if dropped:
                prior = None
        elif prior is None and new_terms and self.veto is not None:
            self._maybe_lift_veto(new_terms, anchor, path_m, t_s)
        if dets.m < 2:
            return Decision("few", "none", self.state, n_planes=dets.m, lock_dropped=dropped)
        t0 = time.perf_counter()
        c0 = time.thread_time()
        self._ruled_out = 0
        dec = self._update(dets, model, anchor, path_m, t_s, prior, t0, outside)
        return dataclasses.replace(dec, match_cpu_s=time.thread_time() - c0,
                                   prior_ruled_out=self._ruled_out, lock_dropped=dropped)

    def _drift(self) -> tuple[float, float, float]:
        c = self.cfg
        return (c.xy_rw_m_per_sqrt_m, c.yaw_rw_rad_per_sqrt_m, c.yaw_rw_rad_per_sqrt_s)

    def _watch_lock(self, terms: list[Term], prior: Prior, anchor: FloatArray,
                    path_m: float, t_s: float) -> bool:
        """TRACKING: compare the new outside statements with the propagated lock; drop the
        lock (LOST, the lock vetoed) when they keep contradicting it (`LockWatch`)."""
        self.watch.observe(terms, prior.x, prior.cov, anchor, path_m, t_s)
        alt = self.watch.verdict(prior.x, anchor, path_m, t_s, self.mcfg, self._drift())
        if alt is None:
            return False
        kinds = {term_kind(h.term) for h in self.watch.held}
        self._lose()
        self.veto = (_Estimate(prior.x.copy(), prior.cov.copy(), anchor.copy(), path_m, t_s),
                     kinds)
        self.drops += 1
        return True

    def _maybe_lift_veto(self, terms: list[Term], anchor: FloatArray, path_m: float,
                         t_s: float) -> None:
        """LOST after a drop: a new statement of a kind that contradicted the dropped lock
        which now agrees with it lifts its veto (the sources changed their minds)."""
        assert self.veto is not None
        est, kinds = self.veto
        p = propagate(est, anchor, path_m, t_s, self.cfg)
        for t in terms:
            if term_kind(t) in kinds and self.watch.agrees(t, p.x, p.cov, anchor):
                self.veto = None
                return

    def _update(self, dets: Detections, model: WallModel, anchor: FloatArray, path_m: float,
                t_s: float, prior: Prior | None, t0: float,
                outside: OutsidePrior | None = None) -> Decision:
        if prior is None:
            own, held = self._memory_prior(anchor, path_m, t_s)
            starts = [propagate(e, anchor, path_m, t_s, self.cfg).x for e in self.recent]
            if held is not None:
                starts.append(held.x)
            extra = np.stack(starts) if starts else None
            fav = None
            if outside is not None and outside.terms:
                def fav(xs: FloatArray, o: OutsidePrior = outside) -> BoolArray:
                    return plausible(o, xs, anchor, self.cfg.gate_chi2)
            res = match(dets, model, self.mcfg, anchor, None, self.rng, extra=extra,
                        favoured=fav)
            self.last_result = res
            self.recent = [_Estimate(c.x.copy(), c.cov.copy(), anchor.copy(), path_m, t_s)
                           for c in res.candidates]
            return self._update_lost(res, dets, anchor, path_m, t_s, t0, outside, own)
        cfg = self.cfg
        if (self.since_full + 1 < cfg.verify_every and self.full_support > 0.0
                and _sigma_xy(prior.cov) <= cfg.fast_sigma_m):
            res = match(dets, model, self.mcfg, anchor, prior, self.rng, fast=True)
            c = res.best
            if (self._usable(c) and c is not None
                    and c.support >= cfg.fast_min_ratio * self.full_support
                    and mahalanobis2(c, prior, self.mcfg) <= cfg.gate_chi2):
                self.since_full += 1
                self.last_result = res
                return self._accept(c, res, dets, anchor, path_m, t_s,
                                    time.perf_counter() - t0)
        res = match(dets, model, self.mcfg, anchor, prior, self.rng)
        self.last_result = res
        self.since_full = 0
        return self._update_tracking(res, prior, dets, anchor, path_m, t_s,
                                     time.perf_counter() - t0)

    def _memory_prior(self, anchor: FloatArray, path_m: float, t_s: float
                      ) -> tuple[OutsidePrior | None, Prior | None]:
        """The lost lock's own estimate (`lost_memory`) carried to `anchor`, as a prior of
        two terms (the device's position there and the transform's yaw), and the carried
        estimate itself. Its covariance is the lock's as published (stale directions
        included), grown by the drift model, plus

        * half the matcher's own resolution in each axis, (distinct_xy_m / 2)^2 and
          (distinct_yaw_rad / 2)^2: the lock was lost because its matches stopped fitting,
          so its last estimate may already be off by an amount its own covariance does not
          show, and the memory must not choose between candidates the matcher itself does
          not tell apart;
        * the drift measured, (sqrt(2) rate D)^2 over the D metres walked since (VIO drift
          is systematic: it grows with D, not sqrt(D)).

        (None, None) without a memory or once its position sigma exceeds
        `max_prior_sigma_m` (then it is forgotten)."""
        m = self.memory
        if m is None:
            return None, None
        held = propagate(m, anchor, path_m, t_s, self.cfg)
        drift = math.sqrt(2.0) * self.drift_rate_per_m * max(0.0, path_m - m.path_m)
        cov = held.cov.copy()
        cov[0:2, 0:2] += np.eye(2) * (drift * drift + (0.5 * self.mcfg.distinct_xy_m) ** 2)
        cov[2, 2] += (0.5 * self.mcfg.distinct_yaw_rad) ** 2
        if _sigma_xy(cov) > self.cfg.max_prior_sigma_m:
            self.memory = None
            return None, None
        held = Prior(held.x, cov)
        own = (PointTerm(anchor.copy(), held.x[0:2].copy(), cov[0:2, 0:2].copy()),
               HeadingTerm(float(held.x[2]), float(cov[2, 2])))
        return OutsidePrior(own, ("lost lock",)), held

    def _accept(self, c: Candidate, res: MatchResult, dets: Detections, anchor: FloatArray,
                path_m: float, t_s: float, dt: float) -> Decision:
        pub = (c.cov if c.cov_fix is None else c.cov_fix).copy()
        if self.cfg.stale_drift_cov:
            # the drift along directions the fresh planes have not constrained for a while
            # (a corridor's length): a floor on the published covariance only (the
            # estimate, the prior's window and gate keep the match's own)
            stale = self.stale.update(path_m, self.drift_rate_per_m,
                                      c.fresh_position_information(dets.weight >= FRESH_WEIGHT))
            pub[:2, :2] = StaleDirections.floor(pub[:2, :2], stale)
        self.est = _Estimate(c.x.copy(), c.cov.copy(), anchor.copy(), path_m, t_s)
        self.est_published = pub
        self.fails = 0
        self.challenger = None
        return self._decision("accepted", res, dets, dt, c, anchor, pub)

    # ----------------------------------------------------------------- states
    def _lose(self) -> None:
        self.state = LOST
        self.recent = []
        self.tracks = []
        self.evidence.reset()
        self.watch.reset()
        self.est = self.challenger = None
        self.memory = None
        self.fails = 0
        self.full_support = 0.0
        self.stale.reset()

    def _decision(self, status: str, res: MatchResult, dets: Detections, dt: float,
                  c: Candidate | None = None, anchor: FloatArray | None = None,
                  cov: FloatArray | None = None) -> Decision:
        if status == "accepted" and c is not None and anchor is not None and cov is not None:
            return Decision(status, res.mode, self.state, c.transform(anchor), c.x.copy(),
                            cov, anchor.copy(), c.inliers, dets.m, res.n_hypotheses, dt)
        best = res.best
        return Decision(status, res.mode, self.state, inliers=best.inliers if best else 0,
                        n_planes=dets.m, n_hypotheses=res.n_hypotheses, match_s=dt)

    def _usable(self, c: Candidate | None) -> bool:
        """Enough inliers and support (`min_support` to lock, `track_min_support` while
        TRACKING), and the fresh planes explained: a transform that only old planes support
        (drift has moved them) while the planes seen now are outliers no longer describes
        where the device is."""
        min_support = (self.cfg.track_min_support if self.state == TRACKING
                       else self.cfg.min_support)
        return (c is not None and c.inliers >= self.cfg.min_inliers
                and c.support >= min_support
                and (c.fresh < 2 or c.fresh_fraction >= self.cfg.min_fresh_fraction))

    def _update_lost(self, res: MatchResult, dets: Detections, anchor: FloatArray,
                     path_m: float, t_s: float, t0: float,
                     outside: OutsidePrior | None = None,
                     own: OutsidePrior | None = None) -> Decision:
        """LOST: relocalization by a candidate that wins clearly over several updates.

        The refined candidates within `ambiguity_ratio` of the best quality form this
        update's top group; each continues the track of a previous top-group candidate it
        agrees with (propagated by VIO, Mahalanobis gate) or starts one. The tracker locks
        onto the best candidate when (a) it is usable and fully constrained, (b) its track
        has been in the top group in each of the last `confirm_updates` updates, (c) no
        distinct rival reaches `ambiguity_ratio` of its quality now, and (d) no other track
        reaches `ambiguity_ratio` of its quality summed over those updates (a rival only
        counts where it was present). A true twin (symmetric corridor) stays in the top
        group every time and blocks the lock; a wrong candidate that fits a repetitive
        stretch for an update or two does not.

        An outside prior decisive between the top candidates (`priors.choose`) first
        removes those it rules out, so they neither rival the best now nor continue their
        tracks; the remaining candidates go through the same tests. Then the lost lock's
        own estimate (`own`, `lost_memory`) does the same among those that are left: apart
        from the outside sources, so that a memory the drift has carried off cannot cancel
        their choice, and after them, so that it cannot overrule it. A best candidate that
        memory places decisively (`_remembered`) needs no new planes (`LockEvidence`): it
        still needs `confirm_updates` updates and no rival."""
        cfg = self.cfg
        dt = time.perf_counter() - t0
        cands = list(res.candidates)
        if not cands:
            self.tracks = []
            self.evidence.reset()
            return self._decision("no_match", res, dets, dt)
        cands = self._without_veto(cands, anchor, path_m, t_s)
        if not cands:
            self.tracks = []
            self.evidence.reset()
            return self._decision("no_match", res, dets, dt)
        cands = self._outside_choice(cands, outside, anchor)
        cands = self._outside_choice(cands, own, anchor)
        q_best = cands[0].quality
        group = [c for c in cands if c.quality >= cfg.ambiguity_ratio * q_best]
        new_planes = self.evidence.observe(group, dets, anchor, self.mcfg)[0]
        n = cfg.confirm_updates
        tracks: list[tuple[Candidate, list[float]]] = []
        for c in group:
            hist: list[float] = []
            for _, prev_hist, prev_est in self.tracks:
                prior = propagate(prev_est, anchor, path_m, t_s, cfg)
                if mahalanobis2(c, prior, self.mcfg) <= cfg.gate_chi2:
                    hist = prev_hist
                    break
            tracks.append((c, (hist + [c.quality])[-n:]))
        self.tracks = [(c, h, _Estimate(c.x.copy(), c.cov.copy(), anchor.copy(), path_m, t_s))
                       for c, h in tracks]
        best = cands[0]
        if not self._usable(best) or best.null_dims > 0:
            return self._decision("no_match", res, dets, dt)
        hist_best = tracks[0][1]
        remembered = self._remembered(own, best, cands, anchor)
        if rival(best, cands, cfg.ambiguity_ratio, self.mcfg) is not None:
            status = "ambiguous"
        elif len(hist_best) < n or (not remembered and (
                new_planes < cfg.confirm_new_planes or (
                    cfg.confirm_new_planes >= 2
                    and not self.evidence.crosses(0, self.mcfg.min_pair_angle_rad)))):
            status = "confirming"
        else:
            total = sum(hist_best)
            rivals = [sum(h) for c, h in tracks[1:] if distinct(c.x, best.x, self.mcfg)]
            status = "ambiguous" if any(r >= cfg.ambiguity_ratio * total for r in rivals) \
                else "lock"
        if status != "lock":
            return self._decision(status, res, dets, dt)
        self.state = TRACKING
        self.tracks = []
        self.veto = None
        self.memory = None
        self.watch.reset()
        self.full_support = best.support
        self.since_full = 0
        return self._accept(best, res, dets, anchor, path_m, t_s, dt)

    def _remembered(self, own: OutsidePrior | None, best: Candidate,
                    cands: list[Candidate], anchor: FloatArray) -> bool:
        """The lost lock's own estimate places `best` along the walls: that lock was tight
        when last accepted (published position sigma within half the matcher's resolution,
        `distinct_xy_m` / 2: a lock already blurred by stale planes places nothing), the
        memory agrees with `best` (d^2 <= `gate_chi2`) and is decisive
        (`prior_decisive_ratio`) against every other distinct candidate left, so no new
        crossing planes need to confirm it."""
        if own is None or not self.memory_tight:
            return False
        d_best = prior_d2(own, best, anchor)
        if not d_best <= self.cfg.gate_chi2:
            return False
        margin = 2.0 * math.log(self.cfg.prior_decisive_ratio)
        return all(prior_d2(own, c, anchor) - d_best >= margin for c in cands
                   if c is not best and distinct(c.x, best.x, self.mcfg))

    def _without_veto(self, cands: list[Candidate], anchor: FloatArray, path_m: float,
                      t_s: float) -> list[Candidate]:
        """`cands` without those at the lock the outside sources ended (while vetoed)."""
        if self.veto is None:
            return cands
        p = propagate(self.veto[0], anchor, path_m, t_s, self.cfg)
        return [c for c in cands if distinct(c.x, p.x, self.mcfg)]

    def _outside_choice(self, cands: list[Candidate], outside: OutsidePrior | None,
                        anchor: FloatArray) -> list[Candidate]:
        """`cands` without the candidates a decisive outside prior rules out."""
        if outside is None or not outside.terms:
            return cands
        top = [c for c in cands if c.quality >= self.cfg.prior_tie_ratio * cands[0].quality]
        choice = choose(cands, top, outside, anchor, self.cfg.prior_decisive_ratio,
                        self.cfg.gate_chi2, self.mcfg)
        if not choice.ruled_out:
            return cands
        gone = {id(c) for c in choice.ruled_out}
        self._ruled_out += len(gone)
        return [c for c in cands if id(c) not in gone]

    def _update_tracking(self, res: MatchResult, prior: Prior, dets: Detections,
                         anchor: FloatArray, path_m: float, t_s: float, dt: float) -> Decision:
        cfg = self.cfg
        usable = [c for c in res.candidates if self._usable(c)]
        consistent = [c for c in usable if mahalanobis2(c, prior, self.mcfg) <= cfg.gate_chi2]
        others = [c for c in usable if c not in consistent and c.null_dims == 0]
        top_other = others[0] if others else None
        if consistent:
            bc = consistent[0]
            if rival(bc, consistent, cfg.ambiguity_ratio, self.mcfg) is not None:
                return self._decision("ambiguous", res, dets, dt)
            clearly_better = (
                top_other is not None and top_other.support > bc.support
                and bc.quality < cfg.ambiguity_ratio * top_other.quality
            )
            if not clearly_better:
                self.full_support = bc.support
                return self._accept(bc, res, dets, anchor, path_m, t_s, dt)
        self.fails += 1
        if top_other is not None and rival(top_other, others, cfg.ambiguity_ratio,
                                           self.mcfg) is None:
            new = _Estimate(top_other.x.copy(), top_other.cov.copy(), anchor.copy(), path_m,
                            t_s)
            if self.challenger is not None:
                prev = propagate(self.challenger, anchor, path_m, t_s, cfg)
                if mahalanobis2(top_other, prev, self.mcfg) <= cfg.gate_chi2:
                    new.count = self.challenger.count + 1
            self.challenger = new
            if new.count >= cfg.switch_updates:
                self.full_support = top_other.support
                self.watch.reset()
                return self._accept(top_other, res, dets, anchor, path_m, t_s, dt)
        if self.fails >= cfg.lost_after_updates:
            held, pub = self.est, self.est_published
            self._lose()
            if cfg.lost_memory and held is not None:
                self.memory = dataclasses.replace(held, cov=pub.copy())
            return self._decision("lost", res, dets, dt)
        return self._decision("contested" if consistent else "rejected", res, dets, dt)
