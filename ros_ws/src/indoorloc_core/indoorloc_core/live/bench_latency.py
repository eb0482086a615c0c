"""`./indoorloc bench latency`: end-to-end latency of the live graph over Fast DDS.

For each output message whose header stamp equals the stamp of an input message (a fix
computed from an image, a pose from a VIO sample, ...), latency = the wall time the
recorder received the output - the wall time the player published that input. The run is
repeated at increasing playback rates; "loses nothing" means every event-driven output
topic (steps, fixes) carries as many messages live as `offline` produces from the same
input (timer-driven outputs follow the wall clock, so their counts differ by design).
p99 is numpy's linearly interpolated percentile: with fewer than 100 messages on a topic it
lies between its two slowest, so the slowest is printed too."""

from __future__ import annotations

import argparse
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import bagio
from ..msgs import stamp_to_ns


def _latencies(publish_log: Path, recorded: Path) -> dict[str, list[float]]:
    pub: dict[int, int] = {}
    for line in publish_log.read_text().splitlines():
        _, stamp, wall = line.split(",")
        pub.setdefault(int(stamp), int(wall))
    out: dict[str, list[float]] = {}
    for m in bagio.iter_messages(recorded):
        h = getattr(m.msg, "header", None)
        if h is None:
            continue
        wall_pub = pub.get(stamp_to_ns(h.stamp))
        if wall_pub is not None:
            out.setdefault(m.topic, []).append((m.stamp_ns - wall_pub) / 1e6)
    return out


def _arguments(ap: Any) -> None:
    ap.add_argument("--scenario", default="corridor_loop", help="simulator scenario")
    ap.add_argument("--seed", type=int, default=11, help="simulator seed (default 11)")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of recording")
    ap.add_argument("--rates", type=float, nargs="+", default=[1.0, 2.0, 4.0, 8.0],
                    help="playback rates to try (default 1 2 4 8)")


def add_bench_latency(sub: Any, name: str) -> None:
    """Register `./indoorloc bench latency` (called by indoorloc_core.cli)."""
    help_ = "live graph over Fast DDS: end-to-end latency per output topic and lossless rate"
    sp = sub.add_parser(name, help=help_, description=help_)
    _arguments(sp)
    sp.set_defaults(func=lambda args: _run(args))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="indoorloc bench latency", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    _arguments(ap)
    return _run(ap.parse_args(argv))


def _run(args: argparse.Namespace) -> int:
    from ..graph import build_components
    from ..offline import run_offline
    from ..sim.scenario import run as simulate
    from .run import EVENT_DRIVEN, run_live

    with tempfile.TemporaryDirectory(prefix="indoorloc-latency-") as tmp:
        work = Path(tmp)
        simulate(args.scenario, args.seed, work / "sim", duration_s=args.duration)
        bag = work / "sim" / "input"
        comps = build_components({"map_server": {"map_path": str(work / "sim")}})
        off = run_offline(bag, work / "offline", comps)
        print(f"latency benchmark: scenario {args.scenario} seed {args.seed}, "
              f"{args.duration:.0f} s of recording, ROS_DOMAIN_ID="
              f"{os.environ.get('ROS_DOMAIN_ID', '0')}, {os.cpu_count()} cores")
        print(f"offline outputs: {off.outputs}")
        print(f"{'rate':>5} {'topic':32s} {'count':>11} {'median_ms':>10} {'p99_ms':>8} "
              f"{'max_ms':>8}")
        best = None
        for rate in args.rates:
            log = work / f"publish_{rate}.csv"
            live = work / f"live_{rate}"
            # wall-clock timers, as a live deployment runs (no /clock)
            rep = run_live(bag, work / "sim", live, rate=rate, publish_log=log, sim_time=False)
            lat = _latencies(log, live)
            lossless = True
            for topic, n_off in sorted(off.outputs.items()):
                n_live = rep.recorded.get(topic, 0)
                if topic in EVENT_DRIVEN:  # timer-driven counts follow the wall clock
                    lossless &= n_live >= n_off
                vals = np.asarray(lat.get(topic, []))
                med = f"{np.median(vals):10.2f}" if vals.size else f"{'-':>10}"
                p99 = f"{np.percentile(vals, 99):8.2f}" if vals.size else f"{'-':>8}"
                top = f"{vals.max():8.2f}" if vals.size else f"{'-':>8}"
                print(f"{rate:5.1f} {topic:32s} {n_live:5d}/{n_off:<5d} {med} {p99} {top}")
            if lossless:
                best = rate
        print(f"highest rate that lost nothing: {best}x" if best else
              "every rate lost messages")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
