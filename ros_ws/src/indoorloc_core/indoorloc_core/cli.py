"""`./indoorloc`: the command line. Each sub-command has --help; errors are one line on
stderr with exit status 2; an interrupted command exits with 130."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .errors import IndoorlocError

ROOT = Path(os.environ.get("INDOORLOC_ROOT", Path(__file__).resolve().parents[4]))
DEMO_DIR = ROOT / "bags" / "demo"


def _eprint(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------- sim
def cmd_sim(args: argparse.Namespace) -> int:
    from .sim import scenario

    if args.list:
        for name, desc in scenario.SCENARIOS.items():
            print(f"{name:20s} {desc}")
        return 0
    if not args.scenario or args.out is None:
        raise IndoorlocError("sim needs --scenario NAME and --out DIR (or --list)")
    def progress(fraction: float) -> None:
        sys.stderr.write(f"\r  simulating {100 * fraction:5.1f} %")
        sys.stderr.flush()

    summary = scenario.run(
        args.scenario, args.seed, Path(args.out), overwrite=args.force,
        progress=progress if sys.stderr.isatty() else None,
        duration_s=args.duration, loops=args.loops, images=not args.no_images,
        camera_rate_hz=args.camera_rate, jpeg_quality=args.jpeg_quality,
        sensor_draws=not args.nominal,
    )
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    print(json.dumps(summary, indent=2, default=str))
    return 0


# ------------------------------------------------------------------------------- offline
def _graph_params(params_file: str | None, map_dir: str | None) -> dict[str, dict[str, Any]]:
    from .params import load_ros_params

    params: dict[str, dict[str, Any]] = {}
    for cfg in sorted((ROOT / "ros_ws" / "src").glob("*/config/*.yaml")):
        for node, values in load_ros_params(cfg).items():
            params.setdefault(node, {}).update(values)
    if params_file:
        for node, values in load_ros_params(params_file).items():
            params.setdefault(node, {}).update(values)
    if map_dir is not None:
        params.setdefault("map_server", {})["map_path"] = str(Path(map_dir).resolve())
    return params


def run_graph_offline(bag: Path, map_dir: str | None, out: Path, params_file: str | None,
                      force: bool) -> Any:
    from .graph import build_components
    from .offline import print_progress, run_offline

    params = _graph_params(params_file, map_dir)
    if map_dir is not None:
        from map_server.bundle import load_map

        # a bad map is an error here, before anything is written
        load_map(map_dir, str(params.get("map_server", {}).get("level", "")))
    components = build_components(params)
    shown = []

    def progress(fraction: float, recording_s: float) -> None:
        shown.append(True)
        print_progress(fraction, recording_s)

    report = run_offline(bag, out, components, overwrite=force,
                         progress=progress if sys.stderr.isatty() else None)
    if shown:
        sys.stderr.write("\r" + " " * 60 + "\r")
    for n in report.notices:
        _eprint(f"  note: {n}")
    return report


def cmd_offline(args: argparse.Namespace) -> int:
    report = run_graph_offline(Path(args.bag), args.map, Path(args.out), args.params, args.force)
    outs = ", ".join(f"{t} {n}" for t, n in sorted(report.outputs.items())) or "none"
    print(f"offline: {report.input_messages} input messages, {report.recording_s:.1f} s of "
          f"recording in {report.wall_s:.2f} s = {report.speed:.0f}x real time")
    print(f"offline: wrote {args.out} (outputs: {outs})")
    return 0


# ------------------------------------------------------------------------------- eval
def cmd_eval(args: argparse.Namespace) -> int:
    from .evaluation import evaluate, format_table

    truth = Path(args.truth)
    out_dir = Path(args.out) if args.out else None
    from .mapsrc import load_walls

    # without --walls, evaluate() draws the walls.csv found beside the truth recording
    walls = load_walls(args.walls) if args.walls else None
    metrics = evaluate(Path(args.bag), truth, out_dir, walls=walls)
    print(format_table(metrics))
    if out_dir is not None:
        print(f"eval: wrote {out_dir}/metrics.json and plots")
    return 0


# ------------------------------------------------------------------------------- demo
def cmd_demo(args: argparse.Namespace) -> int:
    from .evaluation import evaluate, format_table

    src = Path(args.bag) if args.bag else DEMO_DIR
    bag = src / "input"
    if not bag.exists():
        raise IndoorlocError(f"{bag}: demo recording not found")
    out = Path(args.out)
    from map_server.bundle import build_bundle, save_bundle

    from .mapsrc import load_markers, load_walls

    # the contract's flow: map sources -> map bundle (as `map build`) -> offline -> eval
    markers_csv = src / "markers.csv"
    bundle = build_bundle(load_walls(src / "walls.csv"),
                          load_markers(markers_csv) if markers_csv.is_file() else (),
                          name=src.resolve().name)
    save_bundle(bundle, out / "map", overwrite=True)
    print(f"demo: built the map bundle {out / 'map'} ({len(bundle.walls)} wall segments, "
          f"{16 * len(bundle.walls)} bytes of plane model)")
    print(f"demo: running the graph offline over {bag}")
    report = run_graph_offline(bag, str(out / "map"), out / "output", args.params, force=True)
    print(f"demo: {report.recording_s:.1f} s of recording in {report.wall_s:.2f} s "
          f"({report.speed:.0f}x real time)")
    metrics = evaluate(out / "output", bag, out / "eval")
    print(format_table(metrics))
    print(f"demo: metrics and plots in {out / 'eval'}")
    return 0


# ------------------------------------------------------------------------------- test
def cmd_test(args: argparse.Namespace) -> int:
    src = ROOT / "ros_ws" / "src"
    py = sys.executable
    steps: list[tuple[str, list[str]]] = []
    if not args.no_lint:
        steps.append(("ruff", [py, "-m", "ruff", "check", str(src)]))
        steps.append(("mypy", [py, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml")]))
    tests = sorted(str(p) for p in src.glob("*/test") if p.is_dir())
    steps.append(("pytest", [py, "-m", "pytest", "-p", "no:cacheprovider", *tests, *args.pytest]))
    failed = []
    for name, cmd in steps:
        _eprint(f"test: {name}")
        rc = subprocess.call(cmd, cwd=ROOT)
        if name == "pytest" and rc == 5:
            _eprint("test: pytest collected no tests")
        if rc != 0:
            failed.append(f"{name} (exit {rc})")
    if failed:
        _eprint("test: FAILED: " + ", ".join(failed))
        return 1
    _eprint("test: all passed")
    return 0


# ------------------------------------------------------------------------------- map
def _add_map_parser(sub: Any) -> None:
    help_ = ("build, inspect, align and merge maps: build / info / align / merge / bench "
             "(bundle format: docs/maps.md)")
    sp = sub.add_parser("map", help=help_, description=help_)
    try:
        from map_server.cli_map import add_map_commands
    except ImportError as exc:  # not built yet: say so when `map` is used
        reason = str(exc)

        def unavailable(args: argparse.Namespace) -> int:
            raise IndoorlocError(f"the map_server package is not importable ({reason}): "
                                 "run ./indoorloc setup")

        sp.set_defaults(func=unavailable)
        return
    add_map_commands(sp)

    def map_help(args: argparse.Namespace) -> int:  # `map` without a sub-command
        sp.print_help()
        return 2

    sp.set_defaults(func=map_help)


# ------------------------------------------------------------------------------- marker
def _unavailable(package: str, reason: str) -> Callable[[argparse.Namespace], int]:
    def unavailable(args: argparse.Namespace) -> int:
        raise IndoorlocError(f"the {package} package is not importable ({reason}): "
                             "run ./indoorloc setup")

    return unavailable


def _add_marker_parser(sub: Any) -> None:
    help_ = ("marker locator tools: photos / samples / train / calibrate / default-model "
             "(docs/marker_locator.md)")
    sp = sub.add_parser("marker", help=help_, description=help_)
    try:
        from marker_locator.cli_marker import add_marker_commands
    except ImportError as exc:  # not built yet: say so when `marker` is used
        sp.set_defaults(func=_unavailable("marker_locator", str(exc)))
        return
    add_marker_commands(sp)


# ------------------------------------------------------------------------------- bench
#: `./indoorloc bench NAME`: "module:function" that adds NAME to the group (light modules:
#: the work is imported when the benchmark runs)
BENCHES: dict[str, str] = {
    "markers": "marker_locator.cli_marker:add_bench_markers",
    "planes": "plane_matcher.bench:add_bench_planes",
    "fusion": "pdr_fusion.bench:add_bench_fusion",
    "pdr-real": "pdr_fusion.bench:add_bench_pdr_real",
    "latency": "indoorloc_core.live.bench_latency:add_bench_latency",
}


def _add_bench_parser(sub: Any) -> None:
    help_ = "benchmarks that print their figures: " + ", ".join(BENCHES)
    sp = sub.add_parser("bench", help=help_, description=help_)
    bsub = sp.add_subparsers(dest="bench", metavar="BENCH")
    for name, target in BENCHES.items():
        module, fn = target.split(":")
        try:
            getattr(importlib.import_module(module), fn)(bsub, name)
        except (ImportError, AttributeError) as exc:
            bsub.add_parser(name, help=f"(unavailable: {exc})").set_defaults(
                func=_unavailable(module.split(".")[0], str(exc)))

    def bench_help(args: argparse.Namespace) -> int:  # `bench` without a sub-command
        sp.print_help()
        return 2

    sp.set_defaults(func=bench_help)


# ------------------------------------------------------------------------------- nodes
def cmd_nodes(args: argparse.Namespace) -> int:
    from .ament import find_executable
    from .graph import GRAPH

    for node in GRAPH:
        path = find_executable(node.package, node.executable)
        print(f"{node.package:16s} {node.executable:16s} {path}")
    return 0


# ------------------------------------------------------------------------------- live
def _overrides_from(items: list[str] | None) -> dict[str, dict[str, Any]]:
    """`node.param:=value` items into {node: {param: value}} (values parsed as YAML)."""
    import yaml

    out: dict[str, dict[str, Any]] = {}
    for item in items or []:
        if ":=" not in item or "." not in item.split(":=", 1)[0]:
            raise IndoorlocError(f"parameter '{item}' is not NODE.NAME:=VALUE")
        key, value = item.split(":=", 1)
        node, name = key.split(".", 1)
        out.setdefault(node, {})[name] = yaml.safe_load(value)
    return out


def cmd_launch(args: argparse.Namespace) -> int:
    from .live.launcher import graph_specs, launch_forever, parse_remap

    overrides = _overrides_from(args.param)
    if args.map:
        overrides.setdefault("map_server", {})["map_path"] = str(Path(args.map).resolve())
    specs = graph_specs(args.nodes, args.params, overrides,
                        [parse_remap(r) for r in args.remap or []], args.use_sim_time)
    return launch_forever(specs, args.up_timeout)


def cmd_play(args: argparse.Namespace) -> int:
    from .live.player import Player, PlayOptions
    from .live.session import Session

    opts = PlayOptions(args.rate, args.loop, args.topics, args.start_offset, args.clock,
                       wait_for_subscribers_s=args.wait_for_subscribers)
    log = open(args.publish_log, "w") if args.publish_log else None  # noqa: SIM115
    try:
        with Session(f"indoorloc_player_{os.getpid()}") as session:
            player = Player(session.node, Path(args.bag), opts)
            if opts.wait_for_subscribers_s > 0:
                player.wait_for_subscribers(player.topics, opts.wait_for_subscribers_s)

            def on_publish(topic: str, stamp_ns: int, wall_ns: int) -> None:
                if log is not None:
                    log.write(f"{topic},{stamp_ns},{wall_ns}\n")

            stats = player.play(on_publish=on_publish if log is not None else None)
            time.sleep(0.2)  # let the last reliable messages go out
    finally:
        if log is not None:
            log.close()
    print("play: published " + json.dumps(stats.published, sort_keys=True))
    print(f"play: {stats.wall_s:.1f} s, {stats.loops} pass(es)")
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    from .live.recorder import Recorder
    from .live.session import Session

    with Session(f"indoorloc_recorder_{os.getpid()}", use_sim_time=args.use_sim_time) as s:
        rec = Recorder(s.node, Path(args.out), args.topics or None, overwrite=args.force)
        print(f"record: recording {', '.join(args.topics) if args.topics else 'all topics'} "
              f"to {args.out}; Ctrl-C stops", flush=True)
        t0 = time.monotonic()
        try:
            while args.duration is None or time.monotonic() - t0 < args.duration:
                rec.discover()
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        rec.close()
    print("record: wrote " + json.dumps(rec.counts, sort_keys=True))
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from .live.run import compare, run_live

    report = run_live(Path(args.bag), Path(args.map) if args.map else None, Path(args.out),
                      args.params, args.rate, overwrite=args.force,
                      echo=sys.stdout if args.verbose else None)
    print(f"run: graph up in {report.up_s:.1f} s; played {sum(report.played.values())} "
          f"messages; recorded {json.dumps(report.recorded, sort_keys=True)}; "
          f"{report.wall_s:.1f} s")
    if args.compare:
        for topic, row in compare(Path(args.compare), Path(args.out)).items():
            print(f"run: {topic:32s} offline {row['offline']:6d} live {row['live']:6d} "
                  f"matched {row['matched']:6d} max diff {row['max_position_diff_m']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="indoorloc",
        description="Indoor localization from one phone's sensors: VIO + plane matching + "
        "fiducials + PDR on a floor plan. Commands run inside the project's environment "
        "(created by `setup`).",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    def add(name: str, fn: Callable[[argparse.Namespace], int], help_: str) -> Any:
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(func=fn)
        return sp

    sub.add_parser("setup", help="create .venv and build ros_ws (idempotent; run automatically)")

    sp = add("sim", cmd_sim, "simulate a recording that follows the contract, with its map "
             "sources and ground truth")
    sp.add_argument("--scenario", help="scenario name (see --list)")
    sp.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sp.add_argument("--out", help="output folder (DIR/input is the recording)")
    sp.add_argument("--force", action="store_true", help="replace an existing output folder")
    sp.add_argument("--list", action="store_true", help="list the scenarios")
    sp.add_argument("--duration", type=float, help="stop after this many seconds")
    sp.add_argument("--loops", type=int, help="number of loops of the route")
    sp.add_argument("--no-images", action="store_true", help="leave the camera topics out")
    sp.add_argument("--camera-rate", type=float, help="camera frame rate, Hz (2-10)")
    sp.add_argument("--jpeg-quality", type=int, help="JPEG quality of the frames (1-100)")
    sp.add_argument("--nominal", action="store_true", help="keep the documented fixed sensor "
                    "figures instead of drawing them per seed (docs/simulator.md)")

    sp = add("offline", cmd_offline, "run the graph's algorithms over a recording as fast as "
             "possible and write every output topic to a new MCAP recording")
    sp.add_argument("--bag", required=True, help="input recording (rosbag2 folder or .mcap)")
    sp.add_argument("--map", help="map folder (may be left out: nodes that need one stay silent)")
    sp.add_argument("--out", required=True, help="output recording folder")
    sp.add_argument("--params", help="ROS 2 parameters YAML overriding the packages' defaults")
    sp.add_argument("--force", action="store_true", help="replace an existing output")

    sp = add("eval", cmd_eval, "score an output recording against the input's ground truth")
    sp.add_argument("--bag", required=True, help="output recording of offline/run")
    sp.add_argument("--truth", required=True, help="input recording with /ground_truth/*")
    sp.add_argument("--out", help="folder for metrics.json and plots")
    sp.add_argument("--walls", help="walls CSV to draw (default: walls.csv beside the truth)")

    sp = add("demo", cmd_demo, "run the graph over the bundled demo recording and print "
             "its accuracy")
    sp.add_argument("--bag", help="a simulator output folder to use instead of bags/demo")
    sp.add_argument("--out", default=str(ROOT / "results" / "demo"), help="results folder")
    sp.add_argument("--params", help="ROS 2 parameters YAML overriding the defaults")

    sp = add("test", cmd_test, "run every package's tests, ruff and mypy")
    sp.add_argument("--no-lint", action="store_true", help="pytest only")
    sp.add_argument("pytest", nargs=argparse.REMAINDER, help="extra pytest arguments")

    _add_map_parser(sub)
    _add_marker_parser(sub)
    _add_bench_parser(sub)

    add("nodes", cmd_nodes, "list the node executables as `ros2 run` resolves them")

    sp = add("launch", cmd_launch, "start the node graph as separate processes (the installed "
             "executables, as `ros2 run` would); Ctrl-C stops them")
    sp.add_argument("--nodes", nargs="+", help="nodes to start (default: all)")
    sp.add_argument("--params", help="ROS 2 parameters YAML (node_name: ros__parameters:)")
    sp.add_argument("--map", help="map folder for map_server")
    sp.add_argument("-p", "--param", action="append", help="NODE.NAME:=VALUE (repeatable)")
    sp.add_argument("-r", "--remap", action="append", help="FROM:=TO topic remapping")
    sp.add_argument("--use-sim-time", action="store_true", help="nodes run on /clock")
    sp.add_argument("--up-timeout", type=float, default=30.0, help="seconds to come up")

    sp = add("play", cmd_play, "replay a recording onto DDS (as `ros2 bag play`)")
    sp.add_argument("bag", help="recording (rosbag2 folder or .mcap)")
    sp.add_argument("--rate", type=float, default=1.0, help="playback rate (default 1.0)")
    sp.add_argument("--loop", action="store_true", help="play again and again")
    sp.add_argument("--topics", nargs="+", help="only these topics")
    sp.add_argument("--start-offset", type=float, default=0.0, help="skip the first S seconds")
    sp.add_argument("--clock", action="store_true", help="publish /clock (sim time)")
    sp.add_argument("--wait-for-subscribers", type=float, default=0.0,
                    help="wait up to S seconds for each topic to have a subscriber")
    sp.add_argument("--publish-log", help=argparse.SUPPRESS)

    sp = add("record", cmd_record, "record live topics to a rosbag2 MCAP recording")
    sp.add_argument("--out", required=True, help="output recording folder")
    sp.add_argument("topics", nargs="*", help="topics (default: all)")
    sp.add_argument("--duration", type=float, help="stop after S seconds")
    sp.add_argument("--use-sim-time", action="store_true", help="bag time from /clock")
    sp.add_argument("--force", action="store_true", help="replace an existing output")

    sp = add("run", cmd_run, "the whole pipeline live over DDS: launch, play, record, stop")
    sp.add_argument("--bag", required=True, help="input recording")
    sp.add_argument("--map", help="map folder")
    sp.add_argument("--out", required=True, help="output recording folder")
    sp.add_argument("--params", help="ROS 2 parameters YAML")
    sp.add_argument("--rate", type=float, default=1.0, help="playback rate (default 1.0)")
    sp.add_argument("--compare", help="an offline output recording to compare with")
    sp.add_argument("--force", action="store_true", help="replace an existing output")
    sp.add_argument("--verbose", action="store_true", help="show the nodes' output")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args.func(args))
    except IndoorlocError as exc:
        _eprint(f"indoorloc {args.command}: error: {exc}")
        return 2
    except KeyboardInterrupt:
        _eprint(f"indoorloc {args.command}: interrupted")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
