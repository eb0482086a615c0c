"""Benchmarks of pdr_fusion (`./indoorloc bench fusion`, `./indoorloc bench pdr-real`).

`fusion`: measures generalization and tunes nothing. Simulated recordings
(`indoorloc_core.sim`, sensor figures drawn per seed) of each scenario over TUNING seeds
(0, 1, 2: figures that may be used to choose parameters) and HELD-OUT seeds (10-14: never
used for that), reported apart, plus the shared samples made by another tool (map build +
offline + eval as the README runs them). The graph runs offline, scored by
`indoorloc_core.evaluation`: per recording the fused checkpoint RMSE / max, per source
(plane fixes, marker fixes, the fused output) RMSE / max / mean position NEES, the fused
output against the best fix source at that source's own stamps; per scenario and group the
mean and the worst seed; the issue #13 goals as PASS / FAIL. Input subsets (VIO + planes;
IMU + images without VIO; IMU only with a known start; synthetic fixes) are made by taking
topics away from every component's inputs (as if the recording had not had them).

`pdr-real`: the real traces in `../shared/data/` (read in place): the Oxford step counter
(step count error against the foot switches, per trace) and the Tyrex attitude walks
(heading RMSE against motion capture, beside Android's rotation vector and plain gyro
integration).

Figures are printed as measured, goals met or not. Every component runs with its node's
own parameters (the declarations overlaid by config/*.yaml, as `./indoorloc offline` reads
them), the same for every recording; the bench constructs no configuration of its own."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import PdrFusionError

ROOT = Path(os.environ.get("INDOORLOC_ROOT", Path(__file__).resolve().parents[4]))
DATA = ROOT.parent / "shared" / "data"

GOALS = {
    "ckpt_rmse_m": 0.15, "ckpt_max_m": 0.5, "loop_pct": 0.2, "steps_real_pct": 1.0,
    "heading_real_deg": 3.0,
    # issue #13: mean position NEES within 0.5-2x of its dimension (2); the symmetric
    # corridor's max error; the shared samples; marker fixes alone on an office
    "nees_lo": 1.0, "nees_hi": 4.0, "sym_max_m": 1.0, "cs_rmse_m": 0.10, "cs_max_m": 0.30,
    "cs_marker_m": 0.30, "os_rmse_m": 0.073, "markers_alone_m": 0.30,
}
CAMERA = ("/camera/image/compressed", "/camera/camera_info")
IMU = ("/imu/data", "/imu/mag")
VIO = ("/vio/odom", "/vio/planes")
TYREX_DECLINATION_DEG = 1.47
"""World Magnetic Model 2015 declination at the Tyrex site (Inria Grenoble, 45.19 N,
5.73 E) on 2016-05-31 (the benchmark's own context); used to turn magnetic headings into
the motion capture's true-north frame, the same for every estimate."""


def _say(text: str) -> None:
    print(text, flush=True)


# =========================================================================== fusion
TUNING_SEEDS = (0, 1, 2)
"""Seeds whose figures may be used to choose parameters (reported as such)."""
HELDOUT_SEEDS = (10, 11, 12, 13, 14)
"""Seeds never used to choose anything: the figures that measure generalization."""
SCENARIOS = ("corridor_loop", "office", "corridor_symmetric")
SAMPLES_DIR = ROOT.parent / "shared" / "samples"
SAMPLES = ("corridor_short", "office_short")
FUSED = "/localization/odom"
FIX_SOURCES = {"plane": "/plane_matcher/fix", "marker": "/marker_locator/fix"}
QUICK_DURATION_S = 120.0
"""`--quick`: simulated recordings cut to this long (development only; not the figures)."""


@dataclass(frozen=True)
class Subset:
    """One input subset of `bench fusion`: which topics are taken away and how the run is
    built (`graph`: the whole graph offline; `fusion`: pdr_fusion alone, with an optional
    synthetic fix source)."""

    key: str
    label: str
    kind: str  # "graph" | "fusion"
    remove: tuple[str, ...]
    note: str
    expensive: bool
    fix: tuple[tuple[str, Any], ...] = ()


SUBSETS: tuple[Subset, ...] = (
    Subset("all", "all inputs (graph)", "graph", (), "VIO, planes, IMU, magnetometer, images: "
           "whatever plane_matcher and marker_locator publish", False),
    Subset("vio_planes", "VIO + planes (graph)", "graph", (*CAMERA, *IMU), "no IMU, no images",
           True),
    Subset("no_vio", "IMU + images, no VIO (graph)", "graph", VIO, "markers + PDR", True),
    Subset("imu_only", "IMU only, known start", "fusion", (*VIO, *CAMERA),
           "one truth fix at the start (oracle start), then PDR alone", False,
           (("only_first", True), ("start_s", 2.5), ("sigma_m", 0.05), ("yaw_sigma_deg", 1.0))),
    Subset("synthetic", "VIO + IMU + synthetic fixes", "fusion", CAMERA,
           "fixes = truth + 10 cm / 2 deg noise every 5 s (not the graph's)", False,
           (("period_s", 5.0), ("sigma_m", 0.1), ("yaw_sigma_deg", 2.0))),
)
SUBSET_BY_KEY = {s.key: s for s in SUBSETS}


def group_of(seed: int | None, tuning: Sequence[int], heldout: Sequence[int]) -> str:
    """TUNING, HELD-OUT, SAMPLE (no seed: a recording made by another tool) or OTHER."""
    if seed is None:
        return "SAMPLE"
    if seed in heldout:
        return "HELD-OUT"
    if seed in tuning:
        return "TUNING"
    return "OTHER"


def node_params(node: str, map_dir: str | None = None) -> dict[str, Any]:
    """The parameter values a node runs with: its declaration's defaults overlaid by its
    config YAML, exactly as `./indoorloc offline` reads them (`cli._graph_params`), with the
    rclpy shell's own parameters left out (as `graph.build_components` does)."""
    from indoorloc_core.cli import _graph_params
    from indoorloc_core.graph import SHELL_PARAMS

    values = _graph_params(None, map_dir).get(node, {})
    return {k: v for k, v in values.items() if k not in SHELL_PARAMS}


def _graph(map_dir: Path, remove: Sequence[str]) -> list[Any]:
    """The whole graph as `./indoorloc offline` builds it, minus the topics in `remove`."""
    from indoorloc_core.cli import _graph_params
    from indoorloc_core.graph import build_components

    comps = build_components(_graph_params(None, str(map_dir)))
    for c in comps:
        c.inputs = {k: v for k, v in c.inputs.items() if k not in remove}
    return comps


def _fusion_only(remove: Sequence[str], fix: dict[str, Any] | None) -> list[Any]:
    """pdr_fusion alone, built like the offline runner builds it, plus an optional source
    of synthetic fixes (truth + noise; a benchmark device, not a node)."""
    from indoorloc_core.cli import _graph_params
    from indoorloc_core.graph import GRAPH, build_components

    from .synthetic import TruthFixSource

    node = tuple(n for n in GRAPH if n.package == "pdr_fusion")
    comp = build_components(_graph_params(None, None), nodes=node)[0]
    comp.inputs = {k: v for k, v in comp.inputs.items() if k not in remove}
    out: list[Any] = [comp]
    if fix is not None:
        out.append(TruthFixSource(fix))
    return out


def _components(sub: Subset, map_dir: Path, seed: int) -> list[Any]:
    if sub.kind == "graph":
        return _graph(map_dir, sub.remove)
    fix = dict(sub.fix)
    if fix and "only_first" not in fix:
        fix["seed"] = seed
    return _fusion_only(sub.remove, fix or None)


def _loop_closure(metrics: dict[str, Any], path_m: float) -> float | None:
    """Error at the last checkpoint when it is the first one again (a closed loop), in %
    of the path length."""
    ck = metrics["sources"].get(FUSED, {}).get("checkpoints", {})
    lst = ck.get("list") or []
    if len(lst) < 2 or path_m <= 0:
        return None
    a, b = lst[0], lst[-1]
    if math.hypot(a["x"] - b["x"], a["y"] - b["y"]) > 0.5 or b["error_m"] is None:
        return None
    return 100.0 * b["error_m"] / path_m


def summarize_metrics(m: dict[str, Any]) -> dict[str, Any]:
    """The bench's figures of one scored run (`evaluation.evaluate`'s metrics): per source
    (plane fixes, marker fixes, the fused output) RMSE / max / mean position NEES, the fused
    checkpoint errors, and the fused output against the best fix source (the one with the
    lowest own RMSE) at that source's own stamps."""
    srcs = m["sources"]
    out: dict[str, Any] = {"sources": {}}
    for name, topic in (*FIX_SOURCES.items(), ("fused", FUSED)):
        s = srcs.get(topic)
        if s is None:
            continue
        err = s["fix_error_m"] if s["kind"] == "fix" else s["position_error_m"]
        if s["kind"] == "fix" and not s["fix_count"]:
            continue
        if err is None or err["rmse"] is None:
            continue
        nees = s.get("nees_position") or {}
        pose = s.get("nees_pose") or {}
        out["sources"][name] = {
            "topic": topic, "rmse_m": err["rmse"], "max_m": err["max"],
            "count": s["fix_count"] if s["kind"] == "fix" else s["scored_samples"],
            "nees_mean": nees.get("mean"), "nees_in95": nees.get("in_95"),
            "nees_pose_mean": pose.get("mean"),
            "memory": s.get("error_memory"),
        }
    f = srcs.get(FUSED)
    if f is None or not f["scored_samples"]:
        out["status"] = "no /localization/odom (no accepted fix)"
        return out
    ck = f["checkpoints"]
    out.update({
        "status": "ok", "avail": f["availability"],
        "rmse_m": f["position_error_m"]["rmse"], "p95_m": f["position_error_m"]["p95"],
        "max_m": f["position_error_m"]["max"], "ckpt_rmse_m": ck["rmse_m"],
        "ckpt_p95_m": ck["p95_m"], "ckpt_max_m": ck["max_m"],
        "ckpt": f"{ck['count']}/{ck['total']}" if ck["total"] else None,
        "heading_deg": f["heading_error_deg"]["rmse"],
    })
    at = (m.get("fused_at_source_stamps") or {}).get("sources") or {}
    out["vs_source"] = {name: at[t] for name, t in FIX_SOURCES.items() if t in at}
    fixes = [(v["rmse_m"], name) for name, v in out["sources"].items() if name != "fused"]
    best = min(fixes)[1] if fixes else None
    out["best_source"] = best
    c = out["vs_source"].get(best) if best else None
    out["rmse_ratio"] = c["rmse_ratio"] if c else None
    out["max_ratio"] = c["max_ratio"] if c else None
    return out


def _score(sub: Subset, bag: Path, comps: list[Any], out: Path, path_m: float | None = None,
           true_steps: int | None = None, walls: Path | None = None) -> dict[str, Any]:
    from indoorloc_core.evaluation import evaluate
    from indoorloc_core.mapsrc import load_walls
    from indoorloc_core.offline import run_offline

    t0, c0 = time.perf_counter(), time.process_time()
    rep = run_offline(bag, out / "output", comps, overwrite=True)
    m = evaluate(out / "output", bag, out / "eval",
                 walls=load_walls(walls) if walls is not None else None)
    row: dict[str, Any] = {
        "subset": sub.key, "row": sub.label, "note": sub.note,
        "fixes": {k: v for k, v in rep.outputs.items() if k.endswith("/fix")},
        "steps": rep.outputs.get("/pdr/steps", 0), "true_steps": true_steps,
        **summarize_metrics(m),
    }
    if path_m is None:
        path_m = float(m["truth"]["path_length_m"])
    row["loop_pct"] = _loop_closure(m, path_m) if row["status"] == "ok" else None
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    row["cpu_s"] = round(time.process_time() - c0, 1)
    return row


def simulator_fingerprint() -> str:
    """SHA-256 over the simulator's sources (`indoorloc_core.sim`, every .py file in name
    order): a kept recording is reused only if it was made by the same simulator."""
    import hashlib

    from indoorloc_core import sim as sim_pkg

    digest = hashlib.sha256()
    for path in sorted(Path(sim_pkg.__file__).parent.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def _simulate(scenario: str, seed: int, out: Path, duration_s: float | None,
              nominal: bool = False) -> dict[str, Any]:
    """The recording of (scenario, seed) with images, with the sensor figures drawn per seed
    as `./indoorloc sim` draws them (`nominal`: the fixed figures, `sim --nominal`)."""
    from indoorloc_core.sim import scenario as sim

    tag = out / (f"{scenario}_s{seed}" + ("" if duration_s is None else f"_{duration_s:.0f}s")
                 + ("_nominal" if nominal else ""))
    info, stamp = tag / "scenario.json", tag / "simulator.sha256"
    fingerprint = simulator_fingerprint()
    if info.is_file() and stamp.is_file() and stamp.read_text().strip() == fingerprint:
        _say(f"  {scenario} seed {seed}: reusing {tag} (same simulator sources)")
        return {"dir": tag, **json.loads(info.read_text())["summary"]}
    _say(f"  simulating {scenario} seed {seed} ...")
    c0 = time.process_time()
    summary = sim.run(scenario, seed, tag, overwrite=True, images=True, duration_s=duration_s,
                      sensor_draws=not nominal)
    stamp.write_text(fingerprint + "\n")
    _say(f"  simulated {scenario} seed {seed} ({time.process_time() - c0:.0f} s CPU)")
    return {"dir": tag, **summary}


def run_job(job: dict[str, Any]) -> list[dict[str, Any]]:
    """One independent unit of `bench fusion` (a process of its own with --jobs): a
    simulated recording (scenario, seed) with the subsets planned for it, or a shared
    sample (map build + offline + eval, as the README does it)."""
    out = Path(job["out"])
    base = {"scenario": job["scenario"], "seed": job.get("seed"), "group": job["group"]}
    if job["kind"] == "sample":
        return [_run_sample(job, out, base)]
    rec = _simulate(job["scenario"], job["seed"], out / "sim", job.get("duration_s"),
                    bool(job.get("nominal")))
    _say(f"{job['scenario']} seed {job['seed']} ({job['group']}): {rec['duration_s']:.0f} s, "
         f"{rec['path_length_m']:.0f} m, {rec['checkpoints']} checkpoints, {rec['steps']} steps")
    rows = []
    for key in job["subsets"]:
        sub = SUBSET_BY_KEY[key]
        comps = _components(sub, Path(rec["dir"]), int(job["seed"]))
        run_dir = out / "runs" / f"{job['scenario']}_s{job['seed']}" / sub.key
        row = {**base, **_score(sub, Path(rec["dir"]) / "input", comps, run_dir,
                                float(rec["path_length_m"]), rec.get("steps"))}
        _say(f"  {job['scenario']} seed {job['seed']} {sub.label}: {_brief(row)} "
             f"({row['wall_s']:.0f} s, {row['cpu_s']:.0f} s CPU)")
        rows.append(row)
    return rows


def _run_sample(job: dict[str, Any], out: Path, base: dict[str, Any]) -> dict[str, Any]:
    from indoorloc_core.cli import build_parser, run_graph_offline

    src = Path(job["path"])
    run_dir = out / "runs" / job["scenario"]
    map_dir = run_dir / "map"
    t0, c0 = time.perf_counter(), time.process_time()
    args = build_parser().parse_args(
        ["map", "build", "--walls", str(src / "walls.csv"), "--markers",
         str(src / "markers.csv"), "--out", str(map_dir), "--force"])
    with contextlib.redirect_stdout(io.StringIO()):  # its report of the bundle
        args.func(args)
    run_graph_offline(src / "input", str(map_dir), run_dir / "output", None, True)
    from indoorloc_core.evaluation import evaluate
    from indoorloc_core.mapsrc import load_walls

    m = evaluate(run_dir / "output", src / "input", run_dir / "eval",
                 walls=load_walls(src / "walls.csv"))
    row = {**base, "subset": "all", "row": "all inputs (graph)",
           "note": "map build + offline + eval as the README runs them", **summarize_metrics(m)}
    row["loop_pct"] = None
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    row["cpu_s"] = round(time.process_time() - c0, 1)
    _say(f"  sample {job['scenario']}: {_brief(row)} ({row['wall_s']:.0f} s, "
         f"{row['cpu_s']:.0f} s CPU)")
    return row


def _brief(r: dict[str, Any]) -> str:
    if r["status"] != "ok":
        return str(r["status"])
    return (f"fused rmse {_fmt(r['rmse_m'])} max {_fmt(r['max_m'])}, checkpoints "
            f"{_fmt(r['ckpt_rmse_m'])} / {_fmt(r['ckpt_max_m'])} m")


def _fmt(v: Any, spec: str = ".3f") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def plan_jobs(args: argparse.Namespace, known: Sequence[str]) -> tuple[list[dict[str, Any]],
                                                                      list[str]]:
    """The jobs of a run and the notes that say what was left out."""
    notes: list[str] = []
    tuning = list(args.tuning_seeds)
    heldout = list(args.heldout_seeds)
    seeds = list(args.seeds) if args.seeds else [*tuning, *heldout]
    subsets = list(args.subsets)
    full_on = list(args.subset_seeds) if args.subset_seeds is not None else \
        [s for s in (tuning[:1] + heldout[:1]) if s in seeds]
    if args.quick:
        seeds = (tuning[:1] + heldout[:1]) if not args.seeds else seeds[:2]
        subsets = ["all"]
        full_on = []
        notes.append(f"--quick: seeds {seeds}, all inputs only, recordings cut to "
                     f"{QUICK_DURATION_S:.0f} s: for development, not the figures")
    jobs: list[dict[str, Any]] = []
    for scenario in args.scenarios:
        if scenario not in known:
            notes.append(f"scenario {scenario}: not in this simulator (skipped; known: "
                         f"{', '.join(known)})")
            continue
        for seed in seeds:
            run = [k for k in subsets if not SUBSET_BY_KEY[k].expensive or seed in full_on]
            jobs.append({"kind": "sim", "scenario": scenario, "seed": seed,
                         "group": group_of(seed, tuning, heldout), "subsets": run,
                         "out": str(args.out), "nominal": bool(args.nominal),
                         "duration_s": QUICK_DURATION_S if args.quick else None})
    if args.nominal:
        notes.append("--nominal: the simulator's fixed sensor figures, not drawn per seed")
    dear = [SUBSET_BY_KEY[k].label for k in subsets if SUBSET_BY_KEY[k].expensive]
    if dear:
        notes.append(f"subsets {', '.join(dear)} run on seeds {full_on} only "
                     "(--subset-seeds); the others on every seed")
    if not args.no_samples:
        for name in SAMPLES:
            path = Path(args.samples) / name
            if not (path / "input").exists():
                notes.append(f"sample {name}: {path} not found (skipped)")
                continue
            jobs.append({"kind": "sample", "scenario": name, "path": str(path),
                         "group": "SAMPLE", "out": str(args.out)})
    return jobs, notes


def cmd_fusion(args: argparse.Namespace) -> int:
    from indoorloc_core.sim.scenario import SCENARIOS as KNOWN

    if args.seed is not None:
        args.seeds = [args.seed, *(args.seeds or [])]
    for k in args.subsets:
        if k not in SUBSET_BY_KEY:
            raise PdrFusionError(f"--subsets {k}: unknown (known: {', '.join(SUBSET_BY_KEY)})")
    if args.jobs < 1:
        raise PdrFusionError(f"--jobs {args.jobs}: must be at least 1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    args.out = str(out)
    jobs, notes = plan_jobs(args, list(KNOWN))
    t0 = time.perf_counter()
    for n in notes:
        _say(f"note: {n}")
    _say(f"bench fusion: {len(jobs)} recordings, {args.jobs} in parallel; parameters: the "
         "nodes' own (config/*.yaml over the declarations), the same for every recording")
    rows: list[dict[str, Any]] = []
    if args.jobs > 1 and len(jobs) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx) as pool:
            for part in pool.map(run_job, jobs):
                rows.extend(part)
    else:
        for job in jobs:
            rows.extend(run_job(job))
    summary = summarize(rows, notes)
    summary["wall_s"] = round(time.perf_counter() - t0, 1)
    summary["options"] = {"scenarios": list(args.scenarios), "seeds": args.seeds,
                          "tuning_seeds": list(args.tuning_seeds),
                          "heldout_seeds": list(args.heldout_seeds), "quick": args.quick,
                          "subsets": list(args.subsets), "jobs": args.jobs,
                          "nominal": args.nominal}
    print_fusion(summary)
    path = Path(args.json) if args.json else out / "summary.json"
    path.write_text(json.dumps(summary, indent=2, default=str) + "\n")
    _say(f"bench fusion: {summary['wall_s']:.0f} s wall; wrote {path}")
    return 0


# --------------------------------------------------------------------------- aggregation
#: figures aggregated per scenario and group: key -> how the worst seed is picked
AGG_KEYS: dict[str, str] = {
    "ckpt_rmse_m": "max", "ckpt_max_m": "max", "rmse_m": "max", "max_m": "max",
    "plane_rmse_m": "max", "plane_max_m": "max", "plane_nees": "nees",
    "marker_rmse_m": "max", "marker_max_m": "max", "marker_nees": "nees",
    "fused_nees": "nees", "rmse_ratio": "max", "max_ratio": "max",
}


def flat(r: dict[str, Any]) -> dict[str, Any]:
    """The aggregated figures of one all-inputs row as a flat mapping."""
    f = {k: r.get(k) for k in ("ckpt_rmse_m", "ckpt_max_m", "rmse_m", "max_m", "rmse_ratio",
                               "max_ratio")}
    for name in ("plane", "marker", "fused"):
        s = r.get("sources", {}).get(name) or {}
        if name != "fused":
            f[f"{name}_rmse_m"] = s.get("rmse_m")
            f[f"{name}_max_m"] = s.get("max_m")
        f[f"{name}_nees"] = s.get("nees_mean")
    return f


def _worst(values: list[float], how: str) -> float:
    if how == "nees":  # farthest from the right value (2) by ratio, either way
        return max(values, key=lambda v: abs(math.log(max(v, 1e-12) / 2.0)))
    return max(values)


def aggregate(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per `scenario|group` over the all-inputs rows: the mean and the worst seed of each
    figure of `AGG_KEYS` (None where no seed has it), the seeds and the failed runs."""
    out: dict[str, dict[str, Any]] = {}
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if r["subset"] == "all":
            groups.setdefault(f"{r['scenario']}|{r['group']}", []).append(r)
    for key, rs in groups.items():
        ok = [flat(r) for r in rs if r["status"] == "ok"]
        mean: dict[str, float | None] = {}
        worst: dict[str, float | None] = {}
        for k, how in AGG_KEYS.items():
            vals = [float(f[k]) for f in ok if f.get(k) is not None]
            mean[k] = float(np.mean(vals)) if vals else None
            worst[k] = _worst(vals, how) if vals else None
        out[key] = {"seeds": [r["seed"] for r in rs], "failed": [r["seed"] for r in rs
                                                                 if r["status"] != "ok"],
                    "mean": mean, "worst": worst}
    return out


def _check(name: str, group: str, rows: Sequence[dict[str, Any]],
           test: Any) -> dict[str, Any]:
    """One goal over `rows`: PASS when `test(row)` holds on every row (None: not measurable
    on that row, reported as n/a); a row without a fused output fails."""
    fails, na = [], []
    for r in rows:
        tag = r["scenario"] if r["seed"] is None else f"{r['scenario']} s{r['seed']}"
        v = test(r) if r["status"] == "ok" else False
        if v is None:
            na.append(tag)
        elif not v:
            fails.append(tag)
    if not rows or len(na) == len(rows):
        verdict = "n/a"
    else:
        verdict = "FAIL" if fails else "PASS"
    return {"goal": name, "group": group, "verdict": verdict, "rows": len(rows),
            "failed": fails, "not_measured": na}


def _le(v: Any, bound: float) -> bool | None:
    return None if v is None else bool(v <= bound)


def _nees_ok(r: dict[str, Any], fused: bool = False) -> bool | None:
    vals = [s["nees_mean"] for k, s in r.get("sources", {}).items()
            if s.get("nees_mean") is not None and (k == "fused") == fused]
    if not vals:
        return None
    return all(GOALS["nees_lo"] <= v <= GOALS["nees_hi"] for v in vals)


def _never_worse(r: dict[str, Any]) -> bool | None:
    if r.get("rmse_ratio") is None or r.get("max_ratio") is None:
        return None
    return bool(r["rmse_ratio"] <= 1.0 and r["max_ratio"] <= 1.0)


def _nees_checks(group: str, rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    span = f"{GOALS['nees_lo']:g}-{GOALS['nees_hi']:g}"
    return [_check(f"mean position NEES of each fix source (plane, marker) within {span}",
                   group, rows, _nees_ok),
            _check(f"mean position NEES of the fused output within {span}", group, rows,
                   lambda r: _nees_ok(r, fused=True))]


def verdicts(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The issue's goals, each as PASS / FAIL / n/a, per group (TUNING reported apart)."""
    allin = [r for r in rows if r["subset"] == "all"]
    out: list[dict[str, Any]] = []
    for group in ("HELD-OUT", "TUNING", "OTHER"):
        g = [r for r in allin if r["group"] == group]
        if not g:
            continue
        cor = [r for r in g if r["scenario"] == "corridor_loop"]
        if cor:
            out.append(_check(
                f"corridor_loop fused checkpoint RMSE <= {GOALS['ckpt_rmse_m']} m and max <= "
                f"{GOALS['ckpt_max_m']} m on every seed", group, cor,
                lambda r: None if r["ckpt_rmse_m"] is None else
                r["ckpt_rmse_m"] <= GOALS["ckpt_rmse_m"] and r["ckpt_max_m"] <= GOALS[
                    "ckpt_max_m"]))
        out.append(_check("fused never worse than the best single source (RMSE and max at "
                          "its stamps)", group, g, _never_worse))
        out.extend(_nees_checks(group, g))
        sym = [r for r in g if r["scenario"] == "corridor_symmetric"]
        if sym:
            out.append(_check(f"corridor_symmetric fused max error <= {GOALS['sym_max_m']} m",
                              group, sym, lambda r: _le(r["max_m"], GOALS["sym_max_m"])))
        nov = [r for r in rows if r["group"] == group and r["subset"] == "no_vio"
               and r["scenario"] == "office"]
        if nov:
            out.append(_check(f"office, IMU + images without VIO: marker fixes RMSE <= "
                              f"{GOALS['markers_alone_m']} m", group, nov,
                              lambda r: _le((r["sources"].get("marker") or {}).get("rmse_m"),
                                            GOALS["markers_alone_m"])))
    smp = [r for r in allin if r["group"] == "SAMPLE"]
    if smp:
        out.append(_check("fused never worse than the best single source", "SAMPLE", smp,
                          _never_worse))
        out.extend(_nees_checks("SAMPLE", smp))
    cs = [r for r in smp if r["scenario"] == "corridor_short"]
    if cs:
        out.append(_check(
            f"corridor_short fused RMSE <= {GOALS['cs_rmse_m']} m, max <= {GOALS['cs_max_m']} m, "
            f"marker fixes RMSE <= {GOALS['cs_marker_m']} m", "SAMPLE", cs,
            lambda r: r["rmse_m"] <= GOALS["cs_rmse_m"] and r["max_m"] <= GOALS["cs_max_m"]
            and (_le((r["sources"].get("marker") or {}).get("rmse_m"), GOALS["cs_marker_m"])
                 is True)))
    osh = [r for r in smp if r["scenario"] == "office_short"]
    if osh:
        out.append(_check(f"office_short fused RMSE <= {GOALS['os_rmse_m']} m", "SAMPLE", osh,
                          lambda r: _le(r["rmse_m"], GOALS["os_rmse_m"])))
    return out


def summarize(rows: list[dict[str, Any]], notes: list[str]) -> dict[str, Any]:
    order = {"TUNING": 0, "HELD-OUT": 1, "OTHER": 2, "SAMPLE": 3}
    rows = sorted(rows, key=lambda r: (order.get(r["group"], 9), r["scenario"],
                                       -1 if r["seed"] is None else r["seed"],
                                       list(SUBSET_BY_KEY).index(r["subset"])))
    return {"rows": rows, "aggregate": aggregate(rows), "verdicts": verdicts(rows),
            "notes": notes, "goals": GOALS}


# --------------------------------------------------------------------------- printing
def _nees(v: float | None) -> str:
    if v is None:
        return "-"
    return f"{v:.1f}" if v < 1000.0 else f"{v:.0e}"


def _cell(rmse: float | None, mx: float | None, nees: float | None) -> str:
    return f"{_fmt(rmse)}/{_fmt(mx)}/{_nees(nees):>5}"


def _src_cell(r: dict[str, Any], name: str) -> str:
    s = r.get("sources", {}).get(name)
    if not s:
        return f"{'-':>19}"
    return f"{_cell(s['rmse_m'], s['max_m'], s.get('nees_mean')):>19}"


def _pose_nees(r: dict[str, Any], name: str) -> str:
    return _nees((r.get("sources", {}).get(name) or {}).get("nees_pose_mean"))


def _agg_cell(a: dict[str, Any], name: str) -> str:
    if name == "fused":
        return f"{_cell(a['rmse_m'], a['max_m'], a['fused_nees']):>19}"
    return f"{_cell(a[f'{name}_rmse_m'], a[f'{name}_max_m'], a[f'{name}_nees']):>19}"


def print_fusion(summary: dict[str, Any]) -> None:
    rows = summary["rows"]
    allin = [r for r in rows if r["subset"] == "all"]
    head = (f"{'scenario':<18} {'group':<8} {'seed':>5} {'ck_rmse':>7} {'ck_max':>6}  "
            f"{'plane rmse/max/NEES':>19}  {'marker rmse/max/NEES':>19}  "
            f"{'fused rmse/max/NEES':>19}  {'best':>6} {'r_rmse':>6} {'r_max':>6}  "
            f"{'NEES3 pl/mk':>11}")
    _say("")
    _say("all inputs, per recording: fused checkpoint RMSE / max (m); per source RMSE / max "
         "(m, fixes at their own stamps, the fused output at every truth stamp) / mean "
         "position NEES (dimension 2: 2 is right); best = the fix source with the lowest "
         "RMSE; r_rmse / r_max = fused at that source's stamps / that source (<= 1: not worse); "
         "NEES3 = mean (x, y, yaw) NEES of the plane / marker fixes with their cross terms "
         "(dimension 3: 3 is right)")
    _say(head)
    _say("-" * len(head))
    for r in allin:
        seed = "-" if r["seed"] is None else str(r["seed"])
        if r["status"] != "ok":
            _say(f"{r['scenario']:<18} {r['group']:<8} {seed:>5} {r['status']}")
            continue
        _say(f"{r['scenario']:<18} {r['group']:<8} {seed:>5} {_fmt(r['ckpt_rmse_m']):>7} "
             f"{_fmt(r['ckpt_max_m']):>6}  {_src_cell(r, 'plane')}  {_src_cell(r, 'marker')}  "
             f"{_src_cell(r, 'fused')}  {_fmt(r['best_source']):>6} "
             f"{_fmt(r['rmse_ratio'], '.2f'):>6} {_fmt(r['max_ratio'], '.2f'):>6}  "
             f"{_pose_nees(r, 'plane'):>5}/{_pose_nees(r, 'marker'):<5}")
    _say("")
    _say("per scenario and group: mean and worst seed (worst: the largest error or ratio; for "
         "NEES the value farthest from 2 by ratio); TUNING = seeds whose figures may be used "
         "to choose parameters, HELD-OUT = seeds never used for that")
    agg_head = head.replace(" seed", "  agg").rsplit("  ", 1)[0]  # no NEES3 column
    _say(agg_head)
    _say("-" * len(agg_head))
    for key, a in summary["aggregate"].items():
        scenario, group = key.split("|")
        for kind in ("mean", "worst") if len(a["failed"]) < len(a["seeds"]) else ():
            v = a[kind]
            _say(f"{scenario:<18} {group:<8} {kind:>5} {_fmt(v['ckpt_rmse_m']):>7} "
                 f"{_fmt(v['ckpt_max_m']):>6}  {_agg_cell(v, 'plane')}  "
                 f"{_agg_cell(v, 'marker')}  {_agg_cell(v, 'fused')}  {'':>6} "
                 f"{_fmt(v['rmse_ratio'], '.2f'):>6} {_fmt(v['max_ratio'], '.2f'):>6}")
        if a["failed"]:
            _say(f"{scenario:<18} {group:<8} seeds without a fused output: {a['failed']}")
    _print_memory(allin)
    others = [r for r in rows if r["subset"] != "all"]
    if others:
        _print_subsets(others)
    _say("")
    _say("goals (issue #13); TUNING verdicts are on the seeds used to choose parameters:")
    for v in summary["verdicts"]:
        extra = ""
        if v["failed"]:
            extra = f" (failed: {', '.join(v['failed'])})"
        elif v["not_measured"] and v["verdict"] != "n/a":
            extra = f" (not measurable: {', '.join(v['not_measured'])})"
        _say(f"  {v['verdict']:<4} [{v['group']}] {v['goal']}{extra}")
    for n in summary["notes"]:
        _say(f"  note: {n}")


def _memory_cell(r: dict[str, Any], name: str) -> str:
    """`shared 1/10/30 s | yaw RMS deg, NIS, shared at 10 s` of one fix source's
    `error_memory` (docs/evaluation.md), or blanks."""
    m = (r.get("sources", {}).get(name) or {}).get("memory")
    if not m:
        return f"{'-':>14} {'-':>17}"
    sh = "/".join(_fmt(v, ".2f") for v in m["position_shared"])
    ys = m["yaw_shared"][1] if m["yaw_shared"] else None
    yaw = f"{_fmt(m['yaw_rmse_deg'], '.2f')}/{_fmt(m['yaw_nees'], '.2f')}/{_fmt(ys, '.2f')}"
    return f"{sh:>14} {yaw:>17}"


def _print_memory(rows: list[dict[str, Any]]) -> None:
    """How long each fix source's errors last (the evaluation's `error_memory`): the share
    of the normalised position error two fixes 1 / 10 / 30 s apart have in common, and the
    yaw error's RMS (deg), mean normalised square (1 is right) and share at 10 s."""
    _say("")
    _say("fix errors' memory, per recording: pos = share of the normalised position error "
         "still common to fixes 1/10/30 s apart (0: independent, 1: one slowly varying "
         "error); yaw = RMS deg / mean normalised square (1 is right) / share at 10 s")
    head = (f"{'scenario':<18} {'group':<8} {'seed':>5}  {'plane pos':>14} {'plane yaw':>17}  "
            f"{'marker pos':>14} {'marker yaw':>17}")
    _say(head)
    _say("-" * len(head))
    for r in rows:
        if r["status"] != "ok":
            continue
        seed = "-" if r["seed"] is None else str(r["seed"])
        _say(f"{r['scenario']:<18} {r['group']:<8} {seed:>5}  {_memory_cell(r, 'plane')}  "
             f"{_memory_cell(r, 'marker')}")


def _print_subsets(rows: list[dict[str, Any]]) -> None:
    head = (f"{'scenario':<14} {'seed':>4} {'inputs':<30} {'avail':>6} {'rmse':>6} "
            f"{'ck_rmse':>7} {'ck_p95':>6} {'ck_max':>6} {'loop%':>6} {'hdg':>5} {'steps':>10}")
    _say("")
    _say("input subsets: checkpoint errors of /localization/odom (m), loop closure (% of "
         "path), heading RMSE (deg), steps (detected/true)")
    _say(head)
    _say("-" * len(head))
    for r in rows:
        steps = f"{r['steps']}/{r['true_steps']}" if r.get("steps") else "-"
        if r["status"] != "ok":
            _say(f"{r['scenario']:<14} {r['seed']:>4} {r['row']:<30} {r['status']}   "
                 f"steps {steps}")
            continue
        _say(f"{r['scenario']:<14} {r['seed']:>4} {r['row']:<30} {100 * r['avail']:5.1f}% "
             f"{_fmt(r['rmse_m']):>6} {_fmt(r['ckpt_rmse_m']):>7} {_fmt(r['ckpt_p95_m']):>6} "
             f"{_fmt(r['ckpt_max_m']):>6} {_fmt(r['loop_pct'], '.2f'):>6} "
             f"{_fmt(r['heading_deg'], '.2f'):>5} {steps:>10}")
    for r in rows:
        fx = ", ".join(f"{k} {n}" for k, n in r.get("fixes", {}).items()) or "none"
        own = ", ".join(f"{s['topic']} rmse {s['rmse_m']:.3f} m" for k, s in
                        r.get("sources", {}).items() if k != "fused")
        _say(f"  {r['scenario']} s{r['seed']} / {r['row']}: {r['note']}; fixes: {fx}"
             + (f" ({own})" if own else ""))


# =========================================================================== real data
def node_pdr_config(**overrides: Any) -> Any:
    """The dead reckoning's configuration as the node runs it (its declaration and
    config/pdr_fusion.yaml, through `component.build_configs`), with `overrides` of node
    parameters (e.g. `walk_axis="y"` for a phone held for texting)."""
    from .component import build_configs

    return build_configs({**node_params("pdr_fusion"), **overrides})[0]


def _oxford(root: Path) -> list[dict[str, Any]]:
    from .pdr import PdrEngine
    from .realdata import oxford_stats, oxford_traces

    stats = oxford_stats(root)
    rows = []
    cfg = node_pdr_config()
    for tr in oxford_traces(root):
        eng = PdrEngine(cfg)
        for t, a in zip(tr.t_ns.tolist(), tr.accel.tolist()):
            eng.imu(int(t), (a[0], a[1], a[2]), None)
        truth = int(tr.step_ns.size)
        rows.append({"trace": tr.name, "position": tr.position, "steps": eng.detector.count,
                     "true": truth, "stats_true": stats.get(tr.name),
                     "error_pct": 100.0 * (eng.detector.count - truth) / truth})
    return rows


def _tyrex(root: Path, name: str) -> dict[str, Any]:
    from .pdr import PdrEngine
    from .realdata import axis_heading, heading_rmse_deg, quat_to_rotmats, tyrex_walk

    w = tyrex_walk(root, name)
    decl = math.radians(TYREX_DECLINATION_DEG)
    cfg = node_pdr_config(walk_axis="y")
    eng = PdrEngine(cfg)
    # merge the three streams in time order; the IMU sample is the gyro's with the
    # latest accelerometer sample (Android delivers them separately)
    ev = sorted([(t, 0, i) for i, t in enumerate(w.accel[:, 0])]
                + [(t, 1, i) for i, t in enumerate(w.gyro[:, 0])]
                + [(t, 2, i) for i, t in enumerate(w.mag[:, 0])])
    acc = None
    ts, ours = [], []
    for t, kind, i in ev:
        tn = int(round(t * 1e9))
        if kind == 0:
            acc = (float(w.accel[i, 1]), float(w.accel[i, 2]), float(w.accel[i, 3]))
        elif kind == 1 and acc is not None:
            g = w.gyro[i]
            eng.imu(tn, acc, (float(g[1]), float(g[2]), float(g[3])))
            if eng.heading.initialized:
                ts.append(t)
                ours.append(eng.heading.psi)
        elif kind == 2:
            m = w.mag[i]
            eng.mag(tn, (float(m[1]) * 1e-6, float(m[2]) * 1e-6, float(m[3]) * 1e-6))
    ref = axis_heading(w.mocap_r, 1)
    t_ours = np.asarray(ts) + w.offset_s
    e_ours = np.asarray(ours) - decl  # magnetic -> true north
    t_rv = w.rotvec[:, 0] + w.offset_s
    e_rv = axis_heading(quat_to_rotmats(w.rotvec[:, 1:5]), 1) - decl
    t0, t1 = 5.0, float(w.mocap_t[-1])
    ours_rmse, ours_max = heading_rmse_deg(t_ours, e_ours, w.mocap_t, ref, t0, t1)
    rv_rmse, rv_max = heading_rmse_deg(t_rv, e_rv, w.mocap_t, ref, t0, t1)
    # plain gyro integration about the vertical, started from the motion capture at t0
    from .gravity import GravityEstimator
    from .heading import azimuth_rate

    grav = GravityEstimator(cfg.gravity)
    psi = None
    tg, eg = [], []
    prev = None
    acc = None
    for t, kind, i in ev:
        if kind == 0:
            acc = (float(w.accel[i, 1]), float(w.accel[i, 2]), float(w.accel[i, 3]))
        elif kind == 1 and acc is not None:
            g = (float(w.gyro[i, 1]), float(w.gyro[i, 2]), float(w.gyro[i, 3]))
            dt = 0.0 if prev is None else t - prev
            prev = t
            grav.update(dt, acc, g)
            tm = t + w.offset_s
            if psi is None:
                if tm >= t0:
                    ok = np.isfinite(ref)
                    psi = float(np.interp(tm, w.mocap_t[ok], np.unwrap(ref[ok])))
                continue
            psi += azimuth_rate(g, grav.up_b, (0.0, 1.0, 0.0)) * dt
            tg.append(tm)
            eg.append(psi)
    gyro_rmse, gyro_max = heading_rmse_deg(np.asarray(tg), np.asarray(eg), w.mocap_t, ref, t0, t1)
    h = eng.heading
    return {"walk": name, "ours_rmse_deg": ours_rmse, "ours_max_deg": ours_max,
            "android_rv_rmse_deg": rv_rmse, "android_rv_max_deg": rv_max,
            "gyro_only_rmse_deg": gyro_rmse, "gyro_only_max_deg": gyro_max,
            "mag_accepted": h.counts["accepted"], "mag_downweighted": h.counts["downweighted"],
            "mag_rejected": h.counts["rejected"], "gyro_bias_deg_s": math.degrees(h.bias),
            "steps": eng.detector.count}


def cmd_pdr_real(args: argparse.Namespace) -> int:
    data = Path(args.data)
    if not data.is_dir():
        raise PdrFusionError(f"{data}: real data folder not found (the benchmark reads "
                             "../shared/data relative to the repository root)")
    _say("Oxford step counter (Oxford-step-counter/DataSet, CC BY 4.0): step count vs foot "
         "switches; accelerometer only (no gyro: step signal |f| - g)")
    ox = _oxford(data / "oxford_step_counter")
    head = f"{'trace':<34} {'position':<12} {'detected':>8} {'true':>5} {'error':>8}"
    _say(head)
    _say("-" * len(head))
    for r in ox:
        _say(f"{r['trace']:<34} {r['position']:<12} {r['steps']:>8} {r['true']:>5} "
             f"{r['error_pct']:>+7.2f}%")
    worst = max(abs(r["error_pct"]) for r in ox)
    _say(f"goal: <= {GOALS['steps_real_pct']} % on every trace: "
         f"{'met' if worst <= GOALS['steps_real_pct'] else 'NOT met'} (worst {worst:.2f} %)")
    _say("")
    _say("Tyrex attitude (Michel et al., PerCom 2017; CeCILL): heading of the phone's top edge "
         "(y axis) vs motion capture, t >= 5 s, magnetic -> true with WMM declination "
         f"{TYREX_DECLINATION_DEG} deg; Android: its rotation vector; gyro only: calibrated "
         "gyro integrated about the vertical from the motion-capture heading at 5 s")
    rows = []
    for walk in ("Guillaume_Nexus5_NoDist_Texting", "Guillaume_Nexus5_Dist_Texting"):
        rows.append(_tyrex(data / "tyrex_attitude", walk))
    head = (f"{'walk':<34} {'ours rmse/max':>14} {'Android RV':>14} {'gyro only':>14} "
            f"{'mag acc/dw/rej':>16}")
    _say(head)
    _say("-" * len(head))
    for r in rows:
        _say(f"{r['walk']:<34} {r['ours_rmse_deg']:>6.2f}/{r['ours_max_deg']:<7.2f}"
             f"{r['android_rv_rmse_deg']:>6.2f}/{r['android_rv_max_deg']:<7.2f}"
             f"{r['gyro_only_rmse_deg']:>6.2f}/{r['gyro_only_max_deg']:<7.2f} "
             f"{r['mag_accepted']:>5}/{r['mag_downweighted']}/{r['mag_rejected']}")
    worst_h = max(r["ours_rmse_deg"] for r in rows)
    _say(f"goal: heading RMSE <= {GOALS['heading_real_deg']} deg on both walks: "
         f"{'met' if worst_h <= GOALS['heading_real_deg'] else 'NOT met'} "
         f"(worst {worst_h:.2f} deg)")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "pdr_real.json").write_text(json.dumps({"oxford": ox, "tyrex": rows}, indent=2)
                                           + "\n")
        _say(f"bench pdr-real: wrote {out / 'pdr_real.json'}")
    return 0


# =========================================================================== CLI
def add_bench_fusion(sub: Any, name: str = "fusion") -> None:
    """Register `./indoorloc bench fusion`."""
    sp = sub.add_parser(name, help="pdr_fusion over held-out and tuning seeds and the shared "
                        "samples: per source RMSE / max / NEES, fused vs the best source, "
                        "mean and worst seed (docs/pdr_fusion.md)")
    sp.add_argument("--scenarios", nargs="+", default=list(SCENARIOS),
                    help="simulator scenarios (default: " + " ".join(SCENARIOS)
                    + "; one this simulator does not have is skipped with a note)")
    sp.add_argument("--seeds", type=int, nargs="+",
                    help="run only these seeds (default: the tuning and the held-out seeds)")
    sp.add_argument("--seed", type=int, help=argparse.SUPPRESS)  # the old single-seed form
    sp.add_argument("--tuning-seeds", type=int, nargs="+", default=list(TUNING_SEEDS),
                    help="seeds whose figures may be used to choose parameters, reported "
                    "as TUNING (default 0 1 2)")
    sp.add_argument("--heldout-seeds", type=int, nargs="+", default=list(HELDOUT_SEEDS),
                    help="seeds never used to choose anything, reported as HELD-OUT "
                    "(default 10 11 12 13 14)")
    sp.add_argument("--subsets", nargs="+", default=[s.key for s in SUBSETS],
                    help="input subsets (default all: " + ", ".join(
                        f"{s.key} = {s.label}" for s in SUBSETS) + ")")
    sp.add_argument("--subset-seeds", type=int, nargs="*",
                    help="seeds on which the expensive subsets (vio_planes, no_vio) run "
                    "(default: the first tuning and the first held-out seed)")
    sp.add_argument("--samples", default=str(SAMPLES_DIR),
                    help="folder of the shared samples corridor_short, office_short "
                    "(default ../shared/samples; a missing one is skipped with a note)")
    sp.add_argument("--no-samples", action="store_true", help="leave the shared samples out")
    sp.add_argument("--nominal", action="store_true",
                    help="simulate with the fixed sensor figures (sim --nominal) instead of "
                    "the per-seed draws")
    sp.add_argument("--jobs", type=int, default=1,
                    help="recordings run in parallel processes (default 1)")
    sp.add_argument("--quick", action="store_true",
                    help="development: one tuning and one held-out seed, all inputs only, "
                    f"recordings cut to {QUICK_DURATION_S:.0f} s")
    sp.add_argument("--out", default=str(ROOT / "results" / "bench_fusion"),
                    help="results folder (simulated recordings are kept there and reused)")
    sp.add_argument("--json", help="summary JSON (default OUT/summary.json)")
    sp.set_defaults(func=cmd_fusion)


def add_bench_pdr_real(sub: Any, name: str = "pdr-real") -> None:
    """Register `./indoorloc bench pdr-real`."""
    sp = sub.add_parser(name, help="step counting (Oxford) and heading (Tyrex) on the real "
                        "traces in ../shared/data")
    sp.add_argument("--data", default=str(DATA), help="data folder (default ../shared/data)")
    sp.add_argument("--out", help="folder for pdr_real.json")
    sp.set_defaults(func=cmd_pdr_real)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="pdr_fusion.bench")
    sub = p.add_subparsers(dest="bench")
    add_bench_fusion(sub)
    add_bench_pdr_real(sub)
    args = p.parse_args(argv)
    if not getattr(args, "func", None):
        p.print_help()
        return 2
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
