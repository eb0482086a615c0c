"""Calibrating the covariance model on recordings with ground truth: `./indoorloc marker
calibrate --bag IN [--bag IN ...] --out COV.json`.

The locator runs over the recordings with every estimator; each detected tag and each fix
is compared with the truth (the camera pose from `/ground_truth/pose` and the mounting).
Fitted, in this order (`CovarianceModel` documents the model):

1. corner_sigma_px: the RMS per coordinate of the detected corners minus the true
   corners projected through K (all error, random and systematic); corner_fit_sigma_px:
   what the resection's residuals show, sqrt(median(cost_px sigma^2 / ((2N - 4)
   (1 + (P0 / P)^2)))) (the random part, growing on tags of small image perimeter P; 2N
   residuals, about 4 pose parameters left free by the tilt prior).
   The recordings are then replayed with these two;
2. radial[method] for pinhole and mlp: maximum likelihood of the distance errors e_i
   under e_i ~ N(0, sigma_r(d_i, theta_i)^2), i.e. minimise
   sum_i log sigma_i^2 + e_i^2 / sigma_i^2 over (c0, c1, c2, k) >= 0 (L-BFGS-B);
   errors above `outlier_m` (wrong ids, a corner on the wrong edge) are left out;
3. yaw_scale: the heading errors of the resection divided by their predicted sigma,
   z_i = (yaw_i - yaw_true) / sigma_i, scaled so that mean(z^2) = 1 over the views with
   z^2 < 36 (a wrong resection mode is an outlier, not noise). The errors are heavy-tailed,
   so the mean square, not the median, is what the Gaussian has to cover; views within
   `frontal_angle_deg` of head-on are left out of it and give frontal_yaw_sigma_deg
   instead: the RMS of their heading errors (those under 30 deg);
4. pose_scale: likewise from the PnP fixes' horizontal errors, mean(NEES) = 2 (2 dof) over
   the fixes with NEES < 50;
5. tag_yaw_corr: the correlation of the normalised heading errors of successive views of
   the same tags (`fit_tag_yaw_corr`): the share of a tag heading's variance the heading
   tracker treats as shared between views (its state c) rather than white.
6. lateral (l0, l1): replayed with the model of steps 1-5 and no lateral term, the
   horizontal position error of each pinhole / mlp fix left once its heading error is
   known, r = e_xy - C_xy,yaw e_yaw / C_yaw,yaw, taken across the line of sight (the
   direction of C_xy,yaw) (`fit_lateral`): maximum likelihood of
   r ~ N(0, v_i + (l0 + l1 d_i)^2), v_i the conditional variance the fix already claims.

`validation` then reports, per method, the fraction of horizontal errors inside the
fix's 1-sigma and 2-sigma (95 %) ellipses (ideal: 39 % and 95 %)."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import SamplesError
from .fixes import METHODS, CovarianceModel
from .frames import Frame
from .locator import FrameResult, LocatorConfig, MarkerLocator
from .resection import yaw_of
from .samples import Truth, replay

FloatArray = NDArray[np.float64]
#: squared normalised errors above these are gross outliers (z > 6; NEES of 2 dof > 50)
TRIM_Z2_1 = 36.0
TRIM_NEES_2 = 50.0


@dataclass
class Records:
    """Everything calibration and the benchmark compare with the truth."""

    # per tag: method, distance estimate, true distance, true angle (rad)
    dist: list[tuple[str, float, float, float]] = field(default_factory=list)
    corner_err_px: list[float] = field(default_factory=list)  # per coordinate
    fit_var_px2: list[float] = field(default_factory=list)  # cost_px sigma^2 / (2N - 4)
    yaw_z: list[float] = field(default_factory=list)  # resection heading error / sigma
    yaw_err: list[tuple[float, float]] = field(default_factory=list)  # (theta, error) rad
    # per resected heading: (recording, stamp, tag ids, error / the model's sigma)
    yaw_seq: list[tuple[int, int, tuple[int, ...], float]] = field(default_factory=list)
    # per fix: method, horizontal error (2), horizontal covariance (2x2), distance, angle
    fixes: list[tuple[str, FloatArray, FloatArray, float, float]] = field(default_factory=list)
    # per fix: method, (x, y, yaw) error, its published (x, y, yaw) covariance (3x3)
    fixes3: list[tuple[str, FloatArray, FloatArray]] = field(default_factory=list)
    refused: dict[str, int] = field(default_factory=dict)
    frames: int = 0


def collect(bags: Sequence[str | os.PathLike[str]], make_locator: Callable[[str], MarkerLocator],
            methods: Sequence[str] = METHODS, vio: bool = True) -> Records:
    """Replay each recording with a fresh locator (`make_locator(bag)`, its marker table
    set) and compare with the truth; `vio=False` leaves `/vio/odom` out."""
    rec = Records()
    for i, bag in enumerate(bags):
        _collect_one(bag, make_locator(str(bag)), rec, methods, vio, i)
    return rec


def _collect_one(bag: str | os.PathLike[str], loc: MarkerLocator, rec: Records,
                 methods: Sequence[str], vio: bool = True, index: int = 0) -> None:
    truth = Truth.from_bag(bag)
    mnt = loc.config.mounting
    sig_px = loc.config.resolve.sigma_px
    p0 = loc.config.resolve.small_tag_perimeter_px

    def on_frame(fr: Frame, res: FrameResult) -> None:
        pose = truth.at(fr.stamp_ns)
        rec.frames += 1
        if pose is None:
            return
        p_base, r_mb = pose
        r_mc = r_mb @ mnt.r_base_cam
        p_cam = p_base + r_mb @ mnt.t_base_cam
        k = fr.camera.k
        for t in res.tags:
            c = np.array([t.spec.x, t.spec.y, t.spec.z])
            v = p_cam - c
            d_true = float(np.linalg.norm(v))
            ang = math.acos(max(-1.0, min(1.0, float(v @ t.spec.normal) / d_true)))
            for m, d in t.distances.items():
                rec.dist.append((m, d, d_true, ang))
            xc = (t.spec.corners_map() - p_cam) @ r_mc
            if np.all(xc[:, 2] > 0):
                uv = np.column_stack([k[0, 0] * xc[:, 0] / xc[:, 2] + k[0, 2],
                                      k[1, 1] * xc[:, 1] / xc[:, 2] + k[1, 2]])
                rec.corner_err_px.extend((t.corners_ideal - uv).reshape(-1).tolist())
        r = res.resolution
        if r is not None and r.pose is not None and r.status in ("unique", "margin"):
            n = 4 * len(res.tags)
            per = max(float(np.linalg.norm(t.corners_ideal - np.roll(t.corners_ideal, -1,
                                                                     axis=0), axis=1).sum())
                      for t in res.tags)
            grow = 1.0 + (p0 / per) ** 2
            rec.fit_var_px2.append(r.pose.cost_px * sig_px ** 2 / max(2 * n - 4, 1) / grow)
            s = math.sqrt(max(float(r.pose.cov[2, 2]), 1e-12))  # the resection's own sigma
            dy = r.pose.yaw_rad - yaw_of(r_mc)
            dy = math.atan2(math.sin(dy), math.cos(dy))
            t0 = res.tags[0]
            v0 = p_cam - np.array([t0.spec.x, t0.spec.y, t0.spec.z])
            th = math.acos(max(-1.0, min(1.0, float(v0 @ t0.spec.normal)
                                         / float(np.linalg.norm(v0)))))
            rec.yaw_err.append((th, dy))
            rec.yaw_seq.append((index, fr.stamp_ns, tuple(sorted(t.spec.id for t in res.tags)),
                                dy / loc.tag_yaw_sigma(r.pose, res.tags)))
            if th >= math.radians(loc.cov_model.frontal_angle_deg):
                rec.yaw_z.append(dy / s)
        for m, f in res.fixes.items():
            e = (f.p_base - p_base)[0:2]
            # heading of base_link's x axis (the yaw the message's quaternion carries)
            dyaw = math.atan2(f.r_map_base[1, 0], f.r_map_base[0, 0]) - \
                math.atan2(r_mb[1, 0], r_mb[0, 0])
            e3 = np.array([e[0], e[1], math.atan2(math.sin(dyaw), math.cos(dyaw))])
            rec.fixes3.append((m, e3, f.cov[np.ix_([0, 1, 5], [0, 1, 5])].copy()))
            rec.fixes.append((m, e, f.cov[0:2, 0:2].copy(),
                              f.distances_m[0] if f.distances_m else math.nan,
                              f.angles_rad[0] if f.angles_rad else math.nan))
        for reason in res.refused.values():
            rec.refused[reason] = rec.refused.get(reason, 0) + 1

    replay(bag, loc, on_frame, methods, vio=vio)


def nees(rows: Sequence[tuple[FloatArray, FloatArray]]) -> FloatArray:
    """e' C^-1 e of each (error, covariance) pair: the NEES of fixes against the truth."""
    return np.array([float(e @ np.linalg.solve(c, e)) for e, c in rows])


def fit_radial(d_est: FloatArray, d_true: FloatArray, ang: FloatArray, floor_m: float
               ) -> tuple[float, float, float, float]:
    """Maximum-likelihood (c0, c1, c2, k) of sigma_r = (c0 + c1 d + c2 d^2)(1 + k (sec - 1))."""
    from scipy.optimize import minimize

    e2 = (d_est - d_true) ** 2
    d = d_true
    sec = 1.0 / np.maximum(np.cos(np.minimum(np.abs(ang), math.radians(80.0))), 1e-3)

    def nll(x: FloatArray) -> float:
        s = np.maximum((x[0] + x[1] * d + x[2] * d * d) * (1.0 + x[3] * (sec - 1.0)), floor_m)
        return float(np.sum(2.0 * np.log(s) + e2 / (s * s)))

    rms = float(np.sqrt(np.mean(e2)))
    x0 = np.array([max(rms / 2, floor_m), 0.0, rms / max(float(np.mean(d * d)), 1e-6), 0.5])
    r = minimize(nll, x0, method="L-BFGS-B", bounds=[(0.0, None)] * 4)
    x = r.x if r.success or np.all(np.isfinite(r.x)) else x0
    return float(x[0]), float(x[1]), float(x[2]), float(x[3])


def calibrate(bags: Sequence[str | os.PathLike[str]],
              make_locator: Callable[[str, CovarianceModel], MarkerLocator],
              start: CovarianceModel | None = None, outlier_m: float = 3.0,
              progress: Callable[[str], object] | None = None
              ) -> tuple[CovarianceModel, dict[str, Any]]:
    """Fit the covariance model (module doc). `make_locator(bag, model)` builds a locator
    with `model` for one recording. Returns the model and a report."""
    say = progress or (lambda _: None)
    start = start if start is not None else CovarianceModel()
    say("pass 1: corner errors")
    rec = collect(bags, lambda b: make_locator(b, start))
    if len(rec.corner_err_px) < 40 or len(rec.fit_var_px2) < 10:
        raise SamplesError("too few detections with ground truth to calibrate "
                           f"({len(rec.corner_err_px) // 8} tags)")
    ce = np.asarray(rec.corner_err_px)
    ce = ce[np.abs(ce) < 5.0]
    corner = float(np.sqrt(np.mean(ce * ce)))
    fit = float(math.sqrt(float(np.median(rec.fit_var_px2))))
    model = replace(start, corner_sigma_px=corner, corner_fit_sigma_px=min(fit, corner),
                    bearing_sigma_px=corner / math.sqrt(2.0))
    say(f"pass 2: corner sigma {corner:.3f} px, fit sigma {fit:.3f} px")
    rec = collect(bags, lambda b: make_locator(b, model))
    radial = dict(model.radial)
    for m in ("pinhole", "mlp"):
        rows = np.array([(d, t, a) for mm, d, t, a in rec.dist if mm == m], dtype=float)
        if len(rows) < 20:
            continue
        keep = np.abs(rows[:, 0] - rows[:, 1]) < outlier_m
        radial[m] = fit_radial(rows[keep, 0], rows[keep, 1], rows[keep, 2], model.floor_m)
    # the errors are heavy-tailed (most views pin the heading down, a few near head-on or
    # tiny ones do not): the scales match the mean square, which a Gaussian must cover, not
    # the median; only gross outliers (a wrong resection mode) are left out
    yaw_scale = model.yaw_scale
    if len(rec.yaw_z) >= 10:
        z2 = np.asarray(rec.yaw_z) ** 2
        z2 = z2[z2 < TRIM_Z2_1]
        yaw_scale = float(math.sqrt(float(np.mean(z2))))  # z uses the unscaled sigma
    pose_scale = model.pose_scale
    pnp = [(e, c) for m, e, c, _, _ in rec.fixes if m == "pnp"]
    if len(pnp) >= 10:
        n2 = nees(pnp)
        n2 = n2[n2 < TRIM_NEES_2]
        pose_scale = float(math.sqrt(float(np.mean(n2)) / 2.0)) * model.pose_scale
    frontal = model.frontal_yaw_sigma_deg
    fe = np.array([e for th, e in rec.yaw_err if th < math.radians(model.frontal_angle_deg)
                   and abs(e) < math.radians(30.0)])
    if len(fe) >= 10:
        frontal = math.degrees(float(np.sqrt(np.mean(fe * fe))))
    corr = fit_tag_yaw_corr(rec)
    model = replace(model, radial=radial, yaw_scale=yaw_scale, pose_scale=pose_scale,
                    frontal_yaw_sigma_deg=frontal,
                    tag_yaw_corr=model.tag_yaw_corr if corr is None else corr,
                    lateral=(0.0, 0.0))
    say("pass 3: lateral error")
    rec = collect(bags, lambda b: make_locator(b, model))
    lateral = fit_lateral(rec)
    if lateral is not None:
        model = replace(model, lateral=lateral)
    say("pass 4: validation")
    rec = collect(bags, lambda b: make_locator(b, model))
    report = {"frames": rec.frames, "tags": len(rec.corner_err_px) // 8,
              "corner_sigma_px": round(corner, 4), "corner_fit_sigma_px": round(fit, 4),
              "lateral_m": [round(v, 5) for v in model.lateral],
              "validation": validation(rec)}
    return replace(model, info={"bags": [str(b) for b in bags], **report}), report


def lateral_residuals(rec: Records, outlier_m: float = 1.0
                      ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per pinhole / mlp fix with a heading: (r, v, d) of step 6 of the module doc, the
    lateral error left once the heading error is known, the variance the fix claims for it
    and the first tag's distance; |r| >= `outlier_m` (a wrong tag, a wrong mode) left out."""
    r_out, v_out, d_out = [], [], []
    for (m, _, _, d, _), (m3, e3, c3) in zip(rec.fixes, rec.fixes3, strict=True):
        if m != m3 or m not in ("pinhole", "mlp") or not math.isfinite(d):
            continue
        c_py = c3[0:2, 2]
        n = float(np.linalg.norm(c_py))
        if not (c3[2, 2] > 0.0 and n > 0.0):
            continue
        u = c_py / n  # d p / d yaw: across the line of sight
        r = float(u @ (e3[0:2] - c_py * e3[2] / c3[2, 2]))
        v = float(u @ (c3[0:2, 0:2] - np.outer(c_py, c_py) / c3[2, 2]) @ u)
        if abs(r) < outlier_m:
            r_out.append(r)
            v_out.append(max(v, 0.0))
            d_out.append(d)
    return np.array(r_out), np.array(v_out), np.array(d_out)


def fit_lateral(rec: Records) -> tuple[float, float] | None:
    """Maximum-likelihood (l0, l1) >= 0 of r_i ~ N(0, v_i + (l0 + l1 d_i)^2) over
    `lateral_residuals` (module doc, step 6); None with fewer than 20 fixes."""
    from scipy.optimize import minimize

    r, v, d = lateral_residuals(rec)
    if len(r) < 20:
        return None
    r2 = r * r

    def nll(x: FloatArray) -> float:
        var = v + (x[0] + x[1] * d) ** 2 + 1e-12
        return float(np.sum(np.log(var) + r2 / var))

    rms = float(np.sqrt(np.mean(r2)))
    res = minimize(nll, np.array([rms, 0.0]), method="L-BFGS-B", bounds=[(0.0, None)] * 2)
    x = res.x if np.all(np.isfinite(res.x)) else np.array([rms, 0.0])
    return float(x[0]), float(x[1])


def fit_tag_yaw_corr(rec: Records, max_dt_s: float = 1.0) -> float | None:
    """The correlation of the normalised heading errors z of successive resected views of
    the same tags (at most `max_dt_s` apart), sum z_i z_i+1 / sum z_i^2 over those pairs
    (z^2 < 36), in [0, 0.95]; None with fewer than 20 pairs."""
    num = den = 0.0
    n = 0
    seq = sorted(rec.yaw_seq)
    for a, b in zip(seq, seq[1:], strict=False):
        if a[0] != b[0] or a[2] != b[2] or (b[1] - a[1]) * 1e-9 > max_dt_s:
            continue
        if a[3] ** 2 >= TRIM_Z2_1 or b[3] ** 2 >= TRIM_Z2_1:
            continue
        num += a[3] * b[3]
        den += 0.5 * (a[3] ** 2 + b[3] ** 2)
        n += 1
    if n < 20 or den <= 0.0:
        return None
    return min(max(num / den, 0.0), 0.95)


def validation(rec: Records) -> dict[str, dict[str, float]]:
    """Per method: fixes, horizontal RMSE, and the fractions of horizontal errors inside the
    fix's 1-sigma ellipse (Mahalanobis^2 <= 1; 39 % for a true 2-D Gaussian) and its 95 %
    ellipse (Mahalanobis^2 <= 5.99), and the mean NEES of (x, y) (2 is right) and of
    (x, y, yaw) with the published cross terms (3 is right)."""
    out: dict[str, dict[str, float]] = {}
    for m in METHODS:
        rows = [(e, c) for mm, e, c, _, _ in rec.fixes if mm == m]
        if not rows:
            continue
        err = np.array([float(np.hypot(*e)) for e, _ in rows])
        n2 = nees(rows)
        n3 = nees([(e, c) for mm, e, c in rec.fixes3 if mm == m])
        out[m] = {"fixes": len(rows), "rmse_m": round(float(np.sqrt(np.mean(err ** 2))), 4),
                  "in_1sigma": round(float(np.mean(n2 <= 1.0)), 3),
                  "in_95pct": round(float(np.mean(n2 <= 5.991)), 3),
                  "nees_xy": round(float(np.mean(n2)), 2),
                  "nees_xy_yaw": round(float(np.mean(n3)), 2) if n3.size else math.nan}
    return out


def default_make_locator(config: LocatorConfig, net: Any, markers_for: Callable[[str], Any]
                         ) -> Callable[[str, CovarianceModel], MarkerLocator]:
    """`make_locator` for `calibrate`: `config` with the model's pixel noise, the network,
    and the marker table `markers_for(bag)`."""

    def make(bag: str, model: CovarianceModel) -> MarkerLocator:
        cfg = replace(config, resolve=replace(config.resolve, sigma_px=model.corner_sigma_px,
                                              sigma_fit_px=model.corner_fit_sigma_px))
        loc = MarkerLocator(cfg, net, model)
        loc.set_markers(markers_for(bag))
        return loc

    return make

