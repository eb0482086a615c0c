"""`./indoorloc bench markers`: the seed paper's comparison of the three distance
estimators, on held-out simulated frames.

The frames are simulated photo sessions (`photosession.py`) with seeds the packaged models
were not trained on (default 1 and 2; training used 101-103): photos of tags from 2-10 m
and 3-73 deg from the tag's normal, the tag anywhere in the frame, the phone rolled, 640x480
JPEG q80 with the simulator's camera model. The IMU of each photo also carries an
orientation whose yaw is off by N(0, 5 deg) (a phone's rotation-vector sensor indoors).

Printed, per estimator (pinhole f W / w, the network, PnP resection):

1. distance RMSE (and bias) per 2 m distance bin, over the tags detected in the bins;
2. 2D position RMSE of the fixes per distance bin, in two heading conditions:
   "tags only" (heading_source tag: the photo's own tags give the heading, ambiguous
   views are refused) and "heading prior" (heading_source auto: the orientation's yaw
   fused with the tags'); with the share of detected photos that got a fix;
3. the detection rate per distance bin: detected / in view (all four corners inside the
   frame, in the distance and angle ranges);
4. frames per second of the whole per-frame path at 640x480 on one core
   (cv2.setNumThreads(1)): JPEG decode, detection, estimation, fix; and its parts.

With --walks (or --walks-only, without the photo sessions), the node's own configuration
is also scored on simulated walks (`--scenarios`, default office and corridor_loop one lap,
with the simulator's per-seed sensor draws), each with and without /vio/odom: RMSE, max and
mean x/y NEES of the published fixes per walk, then mean and worst per group, the tuning
seeds (`--tuning-seeds`, 0 1 2: the parameters and the covariance calibration were chosen
on them) apart from the held-out ones (`--heldout-seeds`, 10-14); `--bag DIR` adds
recordings made by other tools (a folder with input/ and markers.csv)."""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from indoorloc_core import bagio
from indoorloc_core.fileio import atomic_write_text
from indoorloc_core.mapsrc import load_markers
from indoorloc_core.msgs import stamp_to_ns

from .attitude import imu_sample
from .calibrate import collect, nees
from .component import PARAMS, build_locator
from .estimators import DistanceNet
from .fixes import METHODS
from .frames import Frame
from .images import camera_from_info, gray_from_compressed
from .locator import FrameResult, MarkerLocator
from .photosession import SessionParams, write_session
from .samples import Truth, replay

FloatArray = NDArray[np.float64]
BINS_M = ((2.0, 4.0), (4.0, 6.0), (6.0, 8.0), (8.0, 10.0))
ANGLES_DEG = (3.0, 73.0)
GOAL_RMSE_M = 0.20
GOAL_FPS = 200.0
PAPER = {"pinhole": 1.485, "mlp": 0.369, "pnp": 0.894}
LABELS = {"pinhole": "pinhole f W / w", "mlp": "network (MLP)", "direct": "network, direct d/W",
          "pnp": "PnP resection"}


def _locator(values: dict[str, Any], markers: Any, net: DistanceNet | None) -> MarkerLocator:
    loc = build_locator(values)
    if net is not None:
        loc.net = net
    loc.set_markers(markers)
    return loc


def _in_view(spec: Any, p_cam: FloatArray, r_mc: FloatArray, k: FloatArray, w: int, h: int
             ) -> tuple[bool, float, float]:
    """(all four corners in the frame and the face towards the camera, distance, angle)."""
    c = np.array([spec.x, spec.y, spec.z])
    v = p_cam - c
    d = float(np.linalg.norm(v))
    ang = math.degrees(math.acos(max(-1.0, min(1.0, float(v @ spec.normal) / d))))
    xc = (spec.corners_map() - p_cam) @ r_mc
    if ang >= 90.0 or np.any(xc[:, 2] <= 0.05):
        return False, d, ang
    u = k[0, 0] * xc[:, 0] / xc[:, 2] + k[0, 2]
    vv = k[1, 1] * xc[:, 1] / xc[:, 2] + k[1, 2]
    inside = bool(np.all((u >= 0) & (u <= w - 1) & (vv >= 0) & (vv <= h - 1)))
    return inside, d, ang


def _bin(d: float) -> int:
    for i, (lo, hi) in enumerate(BINS_M):
        if lo <= d < hi or (i == len(BINS_M) - 1 and d == hi):
            return i
    return -1


def _rmse(e: Sequence[float]) -> float:
    return float(np.sqrt(np.mean(np.square(e)))) if len(e) else math.nan


def _fmt(v: float, width: int = 6, prec: int = 3) -> str:
    return f"{v:{width}.{prec}f}" if math.isfinite(v) else " " * (width - 1) + "-"


def score_sessions(bags: Sequence[Path], values: dict[str, Any], net: DistanceNet | None,
                   direct: DistanceNet | None) -> dict[str, Any]:
    """Distance and position errors of every estimator on the photo sessions."""
    dist_err: dict[str, list[list[float]]] = {m: [[] for _ in BINS_M] for m in
                                              (*METHODS, "direct")}
    pos_err: dict[str, dict[str, list[list[float]]]] = {
        cond: {m: [[] for _ in BINS_M] for m in METHODS} for cond in ("tag", "auto")}
    attempts = [0] * len(BINS_M)
    in_view = [0] * len(BINS_M)
    detected = [0] * len(BINS_M)
    wrong_ids = 0
    def score(bag: Path, cond: str) -> None:
        nonlocal wrong_ids
        truth = Truth.from_bag(bag)
        markers = load_markers(bag.parent / "markers.csv")
        table = {m.id: m for m in markers}
        loc = _locator(dict(values, heading_source=cond), markers, net)
        mnt = loc.config.mounting

        def on_frame(fr: Frame, res: FrameResult) -> None:
            nonlocal wrong_ids
            pose = truth.at(fr.stamp_ns)
            if pose is None:
                return
            p_base, r_mb = pose
            r_mc = r_mb @ mnt.r_base_cam
            p_cam = p_base + r_mb @ mnt.t_base_cam
            seen = {t.spec.id: t for t in res.tags}
            if cond == "tag":  # the per-tag figures once, from the first pass
                wrong_ids += len(res.unknown_ids)
                for spec in table.values():
                    ok, d, ang = _in_view(spec, p_cam, r_mc, fr.camera.k, fr.camera.width,
                                          fr.camera.height)
                    b = _bin(d)
                    if not ok or b < 0 or not ANGLES_DEG[0] <= ang <= ANGLES_DEG[1]:
                        continue
                    in_view[b] += 1
                    t = seen.get(spec.id)
                    if t is None:
                        continue
                    detected[b] += 1
                    for m, dm in t.distances.items():
                        dist_err[m][b].append(dm - d)
                    if direct is not None:
                        dd = float(direct.distance(t.features, spec.size_m)[0])
                        dist_err["direct"][b].append(dd - d)
            # the fixes of frames whose (first) tag is in the ranges
            if not res.tags:
                return
            t0 = res.tags[0]
            v0 = p_cam - np.array([t0.spec.x, t0.spec.y, t0.spec.z])
            d0 = float(np.linalg.norm(v0))
            a0 = math.degrees(math.acos(max(-1.0, min(1.0, float(v0 @ t0.spec.normal) / d0))))
            b = _bin(d0)
            if b < 0 or not ANGLES_DEG[0] <= a0 <= ANGLES_DEG[1]:
                return
            if cond == "tag":
                attempts[b] += 1
            for m, f in res.fixes.items():
                pos_err[cond][m][b].append(float(np.hypot(*(f.p_base - p_base)[:2])))

        replay(bag, loc, on_frame, methods=METHODS)

    for bag in bags:
        for cond in ("tag", "auto"):
            score(bag, cond)
    return {"dist": dist_err, "pos": pos_err, "attempts": attempts, "in_view": in_view,
            "detected": detected, "wrong_ids": wrong_ids}


def measure_fps(bag: Path, values: dict[str, Any], net: DistanceNet | None,
                max_frames: int = 400) -> dict[str, float]:
    """Frames per second of decode, decode + detect, and the whole path, on one core."""
    import cv2

    frames: list[tuple[int, Any]] = []
    imu: list[Any] = []
    info = None
    for m in bagio.iter_messages(bag, {"/camera/image/compressed", "/camera/camera_info",
                                      "/imu/data"}):
        if m.topic == "/camera/camera_info" and info is None:
            info = m.msg
        elif m.topic == "/camera/image/compressed" and len(frames) < max_frames:
            frames.append((stamp_to_ns(m.msg.header.stamp), m.msg))
        elif m.topic == "/imu/data":
            imu.append(m.msg)
    if info is None or not frames:
        return {}
    camera = camera_from_info(info)
    markers = load_markers(bag.parent / "markers.csv")
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    out: dict[str, float] = {}
    try:
        loc = _locator(values, markers, net)
        for msg in imu[:200]:
            loc.on_imu(imu_sample(msg, stamp_to_ns(msg.header.stamp)))
        stamp = loc.gravity.stamp_ns or frames[0][0]

        def timed(fn: Any) -> float:
            fn(frames[0][1])  # warm up
            t0 = time.perf_counter()
            for _, msg in frames:
                fn(msg)
            return len(frames) / (time.perf_counter() - t0)

        out["decode"] = timed(gray_from_compressed)
        out["decode+detect"] = timed(lambda msg: loc.detector.detect(gray_from_compressed(msg)))
        out["whole path, " + values["method"]] = timed(
            lambda msg: loc.process(stamp, gray_from_compressed(msg), camera))
        out["whole path, all three"] = timed(
            lambda msg: loc.process(stamp, gray_from_compressed(msg), camera, METHODS))
    finally:
        cv2.setNumThreads(threads)
    return out


def run_bench(args: argparse.Namespace) -> int:
    """The command: make (or reuse) the held-out sessions, score, print."""
    work = Path(args.work)
    values = {p.name: p.default for p in PARAMS}
    net = DistanceNet.load(args.model or None)
    if args.walks_only:
        only = {"walks": bench_walks(work, values, net, args.scenarios, args.tuning_seeds,
                                     args.heldout_seeds, args.bag)}
        if args.json:
            atomic_write_text(args.json, json.dumps(only, indent=1, default=float) + "\n")
        return 0
    try:
        direct: DistanceNet | None = DistanceNet.load(
            Path(__file__).resolve().parent / "models" / "direct_mlp.json")
    except Exception:
        direct = None
    bags = []
    params = SessionParams(photos=args.photos, distance_m=(2.0, 10.0), angle_deg=ANGLES_DEG,
                           orientation_sigma_deg=5.0)
    for seed in args.seeds:
        d = work / f"photos_{seed}_{args.photos}"
        if not (d / "input").exists():
            print(f"bench markers: simulating photo session {seed} ({args.photos} photos)",
                  flush=True)
            write_session(d, seed, params, overwrite=True)
        bags.append(d / "input")
    t0 = time.perf_counter()
    sc = score_sessions(bags, values, net, direct)
    fps = measure_fps(bags[0], values, net)
    result: dict[str, Any] = {"sessions": [str(b.parent) for b in bags], "fps": fps}

    names = [f"{lo:.0f}-{hi:.0f} m" for lo, hi in BINS_M]
    print(f"\nbench markers: {len(bags)} held-out photo sessions (seeds "
          f"{', '.join(map(str, args.seeds))}), {sum(sc['in_view'])} tags in view at "
          f"{BINS_M[0][0]:.0f}-{BINS_M[-1][1]:.0f} m and {ANGLES_DEG[0]:.0f}-"
          f"{ANGLES_DEG[1]:.0f} deg, 640x480 JPEG q80; scored in "
          f"{time.perf_counter() - t0:.0f} s")
    print("\n1. distance RMSE (m) per distance bin [bias]        paper (all)")
    print(f"{'estimator':22s} " + " ".join(f"{n:>14s}" for n in names) + f" {'all':>14s}")
    result["distance_rmse_m"] = {}
    for m in ("pinhole", "mlp", "direct", "pnp"):
        if m == "direct" and direct is None:
            continue
        rows = sc["dist"][m]
        allv = [e for r in rows for e in r]
        cells = [f"{_fmt(_rmse(r))} [{_fmt(float(np.mean(r)) if r else math.nan, 6, 2)}]"
                 for r in rows]
        paper = f"   {PAPER[m]:.3f}" if m in PAPER else ""
        print(f"{LABELS[m]:22s} " + " ".join(f"{c:>14s}" for c in cells)
              + f" {_fmt(_rmse(allv)):>8s} n={len(allv):<4d}" + paper)
        result["distance_rmse_m"][m] = {"bins": [_rmse(r) for r in rows], "all": _rmse(allv),
                                        "n": len(allv)}
    mlp_all = result["distance_rmse_m"]["mlp"]["all"]
    print(f"goal: network distance RMSE <= {GOAL_RMSE_M:.2f} m: "
          f"{'MET' if mlp_all <= GOAL_RMSE_M else 'NOT MET'} ({mlp_all:.3f} m)")

    result["position_rmse_m"] = {}
    for cond, title in (("tag", "tags only (heading_source tag)"),
                        ("auto", "heading prior: IMU orientation, yaw sigma 5 deg, fused (auto)")):
        print(f"\n2. 2D position RMSE (m) of the fixes, {title}  [fixes / detected photos]")
        print(f"{'estimator':22s} " + " ".join(f"{n:>14s}" for n in names) + f" {'all':>14s}")
        result["position_rmse_m"][cond] = {}
        for m in METHODS:
            rows = sc["pos"][cond][m]
            allv = [e for r in rows for e in r]
            cells = [f"{_fmt(_rmse(r))} [{100 * len(r) / max(a, 1):3.0f}%]"
                     for r, a in zip(rows, sc["attempts"])]
            share = 100 * len(allv) / max(sum(sc["attempts"]), 1)
            print(f"{LABELS[m]:22s} " + " ".join(f"{c:>14s}" for c in cells)
                  + f" {_fmt(_rmse(allv)):>8s} [{share:3.0f}%]")
            result["position_rmse_m"][cond][m] = {"bins": [_rmse(r) for r in rows],
                                                  "all": _rmse(allv), "fixes": len(allv)}

    print("\n3. detection rate per distance bin (detected / in view)")
    rates = [d / max(v, 1) for d, v in zip(sc["detected"], sc["in_view"])]
    print(" ".join(f"{n}: {100 * r:5.1f}% ({d}/{v})" for n, r, d, v in
                   zip(names, rates, sc["detected"], sc["in_view"])))
    print(f"ids not in the table reported: {sc['wrong_ids']}")
    result["detection_rate"] = rates

    print("\n4. frames per second at 640x480, one core (cv2.setNumThreads(1))")
    for k, v in fps.items():
        print(f"  {k:28s} {v:7.0f} frames/s")
    whole = fps.get("whole path, " + values["method"], math.nan)
    print(f"goal: whole per-frame path >= {GOAL_FPS:.0f} frames/s: "
          f"{'MET' if whole >= GOAL_FPS else 'NOT MET'} ({whole:.0f} frames/s)")

    if args.walks or args.walks_only:
        result["walks"] = bench_walks(work, values, net, args.scenarios, args.tuning_seeds,
                                      args.heldout_seeds, args.bag)
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=1, default=float) + "\n")
        print(f"\nbench markers: wrote {args.json}")
    return 0


def _walk_row(bag: Path, values: dict[str, Any], net: DistanceNet | None, vio: bool,
              method: str) -> dict[str, float]:
    """The node's configuration on one recording: its published method's fixes against
    the truth (horizontal RMSE, max, mean NEES of x/y: 2 is right, heading RMSE)."""
    markers = load_markers(bag.parent / "markers.csv")

    def make(_bag: str, mk: Any = markers) -> MarkerLocator:
        return _locator(dict(values), mk, net)

    rec = collect([bag], make, methods=[method], vio=vio)
    rows = [(e, c) for mm, e, c, _, _ in rec.fixes if mm == method]
    if not rows:
        return {"fixes": 0.0}
    err = np.array([float(np.hypot(*e)) for e, _ in rows])
    n2 = nees(rows)
    r3 = [(e, c) for mm, e, c in rec.fixes3 if mm == method]
    nees_yaw = np.array([float(e[2] ** 2 / c[2, 2]) for e, c in r3])
    n3 = nees(r3)
    yaw_err = np.degrees([float(e[2]) for e, _ in r3])
    return {"fixes": float(len(rows)), "rmse_m": _rmse(err.tolist()), "max_m": float(err.max()),
            "median_m": float(np.median(err)), "nees_xy": float(np.mean(n2)),
            "in_95pct": float(np.mean(n2 <= 5.991)),
            "yaw_rmse_deg": float(np.sqrt(np.mean(yaw_err ** 2))),
            "nees_yaw": float(np.mean(nees_yaw)), "nees_xy_yaw": float(np.mean(n3))}


def bench_walks(work: Path, values: dict[str, Any], net: DistanceNet | None,
                scenarios: Sequence[str] = ("office", "corridor_loop"),
                tuning: Sequence[int] = (0, 1, 2), heldout: Sequence[int] = (10, 11, 12, 13, 14),
                bags: Sequence[str] = ()) -> dict[str, Any]:
    """The node's own configuration (`values`) on simulated walks (per-seed sensor draws;
    corridor_loop one lap) and on given recordings, with and without /vio/odom: the
    published method's fixes per recording, then mean and worst per group, the tuning seeds
    (those the parameters and the covariance calibration were chosen on) apart from the
    held-out ones."""
    from indoorloc_core.sim import scenario

    method = values["method"]
    groups: list[tuple[str, list[Path]]] = []
    for group, seeds in (("tuning", tuning), ("held-out", heldout)):
        paths = []
        for name in scenarios:
            for seed in seeds:
                d = work / f"walk_{name}_{seed}"
                if not (d / "input").exists():
                    print(f"bench markers: simulating {name} seed {seed}", flush=True)
                    scenario.run(name, seed, d, overwrite=True,
                                 loops=1 if name == "corridor_loop" else None,
                                 sensor_draws=True)
                paths.append(d / "input")
        if paths:
            groups.append((group, paths))
    if bags:
        groups.append(("recordings", [Path(b) / "input" for b in bags]))
    out: dict[str, Any] = {}
    print(f"\n5. walks: the node's configuration, /marker_locator/fix ({method}) against the "
          "truth; NEES = mean x/y NEES (2 is right), then heading RMSE, mean yaw NEES (1) "
          "and mean x/y/yaw NEES (3) of the published covariance")
    print(f"{'group':10s} {'recording':22s} {'vio':>5s} {'fixes':>6s} {'rmse_m':>7s} "
          f"{'max_m':>7s} {'med_m':>7s} {'NEES':>6s} {'in 95%':>7s} {'yaw_deg':>7s} "
          f"{'NEESyaw':>7s} {'NEES3':>7s}")
    for group, paths in groups:
        for vio in (True, False):
            got = []
            for bag in paths:
                r = _walk_row(bag, values, net, vio, method)
                name = bag.parent.name.removeprefix("walk_")
                out[f"{group}/{name}/{'vio' if vio else 'novio'}"] = r
                if not r["fixes"]:
                    print(f"{group:10s} {name:22s} {'yes' if vio else 'no':>5s} {0:6d}")
                    continue
                got.append(r)
                print(f"{group:10s} {name:22s} {'yes' if vio else 'no':>5s} {int(r['fixes']):6d} "
                      f"{r['rmse_m']:7.3f} {r['max_m']:7.3f} {r['median_m']:7.3f} "
                      f"{r['nees_xy']:6.2f} {100 * r['in_95pct']:6.0f}% "
                      f"{r['yaw_rmse_deg']:7.2f} {r['nees_yaw']:7.2f} {r['nees_xy_yaw']:7.1f}",
                      flush=True)
            if len(got) > 1:
                rm = [g["rmse_m"] for g in got]
                ne = [g["nees_xy"] for g in got]
                summ = {"rmse_mean_m": float(np.mean(rm)), "rmse_worst_m": float(max(rm)),
                        "max_worst_m": float(max(g["max_m"] for g in got)),
                        "nees_mean": float(np.mean(ne)), "nees_min": float(min(ne)),
                        "nees_max": float(max(ne))}
                out[f"{group}/summary/{'vio' if vio else 'novio'}"] = summ
                print(f"{group:10s} {'mean / worst':22s} {'yes' if vio else 'no':>5s} "
                      f"{'':6s} {summ['rmse_mean_m']:7.3f} {summ['max_worst_m']:7.3f} "
                      f"{'worst':>7s} {summ['rmse_worst_m']:.3f} m RMSE; NEES "
                      f"{summ['nees_min']:.2f}-{summ['nees_max']:.2f} "
                      f"(mean {summ['nees_mean']:.2f})", flush=True)
    return out
