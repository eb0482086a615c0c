"""The helpers of `./indoorloc bench fusion` / `pdr-real` (not their figures): every
component is built from the node's own parameter declaration, the per-recording figures,
the aggregation over seeds and the goals' verdicts, the plan of a run."""

from __future__ import annotations

import argparse
import ast
import dataclasses
from pathlib import Path
from typing import Any

import pytest

from indoorloc_core.graph import SHELL_PARAMS
from pdr_fusion import bench
from pdr_fusion.component import PARAMS, PdrFusionComponent, build_configs

DECLARED = {p.name: p.default for p in PARAMS}


# --------------------------------------------------------------------------- configuration
def test_pdr_real_runs_the_node_s_own_configuration() -> None:
    pdr, _ = build_configs(DECLARED)
    assert bench.node_pdr_config() == pdr
    assert bench.node_pdr_config(walk_axis="y") == dataclasses.replace(pdr, walk_axis="y")


def test_fusion_bench_components_are_the_node_s_own(tmp_path: Path) -> None:
    comp = bench._fusion_only((), None)[0]
    ref = PdrFusionComponent(DECLARED)
    assert comp.config == ref.config
    assert comp.pdr_config == ref.pdr_config and comp.fusion_config == ref.fusion_config
    (tmp_path / "walls.csv").write_text("x1,y1,x2,y2\n0,0,10,0\n0,0,0,10\n")
    comps = bench._graph(tmp_path, ())
    assert {c.name for c in comps} == {"map_server", "plane_matcher", "marker_locator",
                                       "pdr_fusion"}
    for c in comps:
        declared = {p.name: p.default for p in type(c).params if p.name not in SHELL_PARAMS}
        mine = {k: v for k, v in c.config.items() if k != "map_path"}
        theirs = {k: v for k, v in type(c)(declared).config.items() if k != "map_path"}
        assert mine == theirs, c.name


def test_bench_never_constructs_a_configuration_of_its_own() -> None:
    """A `SomethingConfig(...)` or a default-configured estimator in the bench would be a
    second set of defaults beside the node's (issue #14: pdr-real had PdrConfig())."""
    tree = ast.parse(Path(bench.__file__).read_text(encoding="utf-8"))
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(
                f, ast.Attribute) else ""
            if name.endswith("Config") or (name.endswith("Estimator") and not node.args):
                bad.append(f"{name} at line {node.lineno}")
    assert not bad


# --------------------------------------------------------------------------- figures
def _src(kind: str, rmse: float | None, mx: float | None, nees: float | None,
         count: int = 10) -> dict[str, Any]:
    err = {"rmse": rmse, "median": rmse, "p95": mx, "max": mx}
    return {
        "kind": kind, "fix_count": count if kind == "fix" else None,
        "fix_error_m": err if kind == "fix" else None,
        "position_error_m": err, "scored_samples": count,
        "nees_position": None if nees is None else {"mean": nees, "in_95": 0.9},
        "nees_pose": None if nees is None or kind != "fix" else {"mean": nees + 1.0},
        "availability": 0.9, "heading_error_deg": {"rmse": 1.0, "max": 2.0},
        "checkpoints": {"count": 3, "total": 4, "rmse_m": 0.12, "p95_m": 0.2, "max_m": 0.3,
                        "list": []},
    }


def _metrics(plane: float, marker: float, ratios: dict[str, tuple[float, float]]
             ) -> dict[str, Any]:
    return {
        "sources": {
            "/localization/odom": _src("odometry", 0.1, 0.4, 2.5),
            "/plane_matcher/fix": _src("fix", plane, 2 * plane, 1.5),
            "/marker_locator/fix": _src("fix", marker, 2 * marker, 8.0),
        },
        "fused_at_source_stamps": {"fused": "/localization/odom", "sources": {
            t: {"rmse_ratio": r[0], "max_ratio": r[1]} for t, r in ratios.items()}},
    }


def test_summary_picks_the_best_source_and_its_ratio() -> None:
    s = bench.summarize_metrics(_metrics(0.3, 0.2, {"/plane_matcher/fix": (0.5, 0.6),
                                                    "/marker_locator/fix": (1.2, 0.9)}))
    assert s["status"] == "ok" and s["best_source"] == "marker"
    assert (s["rmse_ratio"], s["max_ratio"]) == (1.2, 0.9)
    assert s["sources"]["plane"] == {"topic": "/plane_matcher/fix", "rmse_m": 0.3,
                                     "max_m": 0.6, "count": 10, "nees_mean": 1.5,
                                     "nees_in95": 0.9, "nees_pose_mean": 2.5,
                                     "memory": None}
    assert s["sources"]["fused"]["rmse_m"] == 0.1 and s["ckpt_max_m"] == 0.3
    m = _metrics(0.3, 0.2, {})
    m["sources"]["/marker_locator/fix"]["fix_count"] = 0  # no marker fixes: plane is best
    s = bench.summarize_metrics(m)
    assert "marker" not in s["sources"] and s["best_source"] == "plane"
    assert s["rmse_ratio"] is None
    m["sources"]["/localization/odom"]["scored_samples"] = 0
    assert bench.summarize_metrics(m)["status"].startswith("no /localization/odom")


def _row(scenario: str, seed: int | None, group: str, ck_rmse: float, ck_max: float,
         ratio: float, nees: float, subset: str = "all") -> dict[str, Any]:
    return {
        "scenario": scenario, "seed": seed, "group": group, "subset": subset, "status": "ok",
        "ckpt_rmse_m": ck_rmse, "ckpt_max_m": ck_max, "rmse_m": ck_rmse, "max_m": ck_max,
        "rmse_ratio": ratio, "max_ratio": ratio,
        "sources": {"plane": {"rmse_m": 0.1, "max_m": 0.2, "nees_mean": nees},
                    "fused": {"rmse_m": ck_rmse, "max_m": ck_max, "nees_mean": 2.0}},
    }


def test_aggregate_gives_the_mean_and_the_worst_seed_per_group() -> None:
    rows = [_row("corridor_loop", 10, "HELD-OUT", 0.10, 0.3, 0.9, 1.0),
            _row("corridor_loop", 11, "HELD-OUT", 0.20, 0.6, 1.1, 5.0),
            _row("corridor_loop", 0, "TUNING", 0.05, 0.1, 0.5, 2.0),
            _row("corridor_loop", 12, "HELD-OUT", 9.0, 9.0, 9.0, 9.0, subset="no_vio")]
    agg = bench.aggregate(rows)
    assert set(agg) == {"corridor_loop|HELD-OUT", "corridor_loop|TUNING"}
    h = agg["corridor_loop|HELD-OUT"]
    assert h["seeds"] == [10, 11]
    assert h["mean"]["ckpt_rmse_m"] == pytest.approx(0.15)
    assert h["worst"]["ckpt_max_m"] == 0.6 and h["worst"]["rmse_ratio"] == 1.1
    assert h["worst"]["plane_nees"] == 5.0  # 5 is farther from 2 (x2.5) than 1 (x0.5)
    assert agg["corridor_loop|TUNING"]["worst"]["ckpt_rmse_m"] == 0.05


def test_verdicts_per_group_name_the_failing_seeds() -> None:
    rows = [_row("corridor_loop", 10, "HELD-OUT", 0.10, 0.3, 0.9, 2.0),
            _row("corridor_loop", 11, "HELD-OUT", 0.10, 0.6, 1.1, 2.0),
            _row("corridor_loop", 0, "TUNING", 0.05, 0.1, 0.5, 2.0),
            _row("office_short", None, "SAMPLE", 0.07, 0.2, 0.8, 0.4)]
    v = {(x["group"], x["goal"].split(" ")[0] + " " + x["goal"].split(" ")[1]): x
         for x in bench.verdicts(rows)}
    ck = v[("HELD-OUT", "corridor_loop fused")]
    assert ck["verdict"] == "FAIL" and ck["failed"] == ["corridor_loop s11"]
    assert v[("TUNING", "corridor_loop fused")]["verdict"] == "PASS"
    assert v[("HELD-OUT", "fused never")]["failed"] == ["corridor_loop s11"]
    nees = {(x["group"], "fused" in x["goal"]): x["verdict"] for x in bench.verdicts(rows)
            if "NEES" in x["goal"]}
    assert nees[("HELD-OUT", False)] == "PASS" and nees[("HELD-OUT", True)] == "PASS"
    assert nees[("SAMPLE", False)] == "FAIL"  # the plane fixes' 0.4
    assert nees[("SAMPLE", True)] == "PASS"  # the fused output's 2.0
    assert v[("SAMPLE", "office_short fused")]["verdict"] == "PASS"
    rows[1]["status"] = "no /localization/odom"  # no output at all fails every goal
    v2 = [x for x in bench.verdicts(rows) if x["group"] == "HELD-OUT"]
    assert all("corridor_loop s11" in x["failed"] for x in v2)


# --------------------------------------------------------------------------- plan
def _args(**kw: Any) -> argparse.Namespace:
    base = {"tuning_seeds": [0, 1, 2], "heldout_seeds": [10, 11, 12, 13, 14], "seeds": None,
            "subsets": [s.key for s in bench.SUBSETS], "subset_seeds": None, "quick": False,
            "scenarios": ["corridor_loop", "nowhere"], "out": "/tmp/x", "no_samples": False,
            "samples": "/nonexistent", "nominal": False}
    return argparse.Namespace(**{**base, **kw})


def test_plan_runs_expensive_subsets_on_the_first_seed_of_each_group() -> None:
    jobs, notes = bench.plan_jobs(_args(), ["corridor_loop", "office"])
    assert [j["seed"] for j in jobs] == [0, 1, 2, 10, 11, 12, 13, 14]
    assert [j["group"] for j in jobs] == ["TUNING"] * 3 + ["HELD-OUT"] * 5
    full = {j["seed"] for j in jobs if "no_vio" in j["subsets"]}
    assert full == {0, 10}
    assert all("all" in j["subsets"] and "imu_only" in j["subsets"] for j in jobs)
    assert any("nowhere" in n for n in notes)
    assert any("corridor_short" in n and "not found" in n for n in notes)
    assert any("seeds [0, 10]" in n for n in notes)
    jobs, notes = bench.plan_jobs(_args(quick=True), ["corridor_loop"])
    assert [(j["seed"], j["subsets"], j["duration_s"]) for j in jobs] == [
        (0, ["all"], bench.QUICK_DURATION_S), (10, ["all"], bench.QUICK_DURATION_S)]
    jobs, _ = bench.plan_jobs(_args(seeds=[7]), ["corridor_loop"])
    assert [j["group"] for j in jobs] == ["OTHER"]


# --------------------------------------------------------------------------- recording cache
def test_a_kept_recording_is_reused_only_from_the_same_simulator(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from indoorloc_core.sim import scenario as sim

    made: list[Path] = []

    def fake_run(scenario: str, seed: int, tag: Path, **_: Any) -> dict[str, Any]:
        made.append(tag)
        tag.mkdir(parents=True, exist_ok=True)
        summary = {"duration_s": 1.0}
        (tag / "scenario.json").write_text(bench.json.dumps({"summary": summary}))
        return summary

    monkeypatch.setattr(sim, "run", fake_run)
    first = bench._simulate("office", 3, tmp_path, None)
    assert len(made) == 1 and first["duration_s"] == 1.0
    bench._simulate("office", 3, tmp_path, None)
    assert len(made) == 1  # same simulator sources: reused
    (Path(first["dir"]) / "simulator.sha256").write_text("another simulator\n")
    bench._simulate("office", 3, tmp_path, None)
    assert len(made) == 2  # made by other sources: simulated again
    assert len(bench.simulator_fingerprint()) == 64
